"""Foxglove's well-known JSON schemas that the viewer draws, and converters to them.

Field names follow Foxglove's published JSON Schemas exactly (foxglove-sdk
``schemas/jsonschema/{FrameTransform,PoseInFrame,Log}.json``); the viewer matches on the schema
*name* (``foxglove.FrameTransform`` ...) and then reads these fields. Pure: no I/O, no clock.
"""

from __future__ import annotations

import logging
import math
from enum import IntEnum
from typing import Any

JsonSchema = dict[str, Any]

_TIME: JsonSchema = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}


def _vector3(description: str) -> JsonSchema:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {axis: {"type": "number"} for axis in ("x", "y", "z")},
        "required": ["x", "y", "z"],
    }


def _quaternion(description: str) -> JsonSchema:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {axis: {"type": "number"} for axis in ("x", "y", "z", "w")},
        "required": ["x", "y", "z", "w"],
    }


FRAME_TRANSFORM_SCHEMA: JsonSchema = {
    "title": "foxglove.FrameTransform",
    "description": "Pose of the child frame in the parent frame (here base_link in odom)",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Time of the transform"},
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _vector3("Child origin in the parent frame, m"),
        "rotation": _quaternion("Child orientation in the parent frame"),
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

POSE_IN_FRAME_SCHEMA: JsonSchema = {
    "title": "foxglove.PoseInFrame",
    "description": "The robot's pose in a reference frame",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Time of the pose"},
        "frame_id": {"type": "string"},
        "pose": {
            "title": "foxglove.Pose",
            "type": "object",
            "properties": {
                "position": _vector3("Position, m"),
                "orientation": _quaternion("Orientation"),
            },
            "required": ["position", "orientation"],
        },
    },
    "required": ["timestamp", "frame_id", "pose"],
}


class LogLevel(IntEnum):
    """foxglove.LogLevel: note UNKNOWN is 0, so DEBUG..FATAL are 1..5."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


LOG_SCHEMA: JsonSchema = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Time of the log message"},
        "level": {
            "title": "foxglove.LogLevel",
            "oneOf": [{"title": level.name, "const": int(level)} for level in LogLevel],
        },
        "message": {"type": "string"},
        "name": {"type": "string", "description": "Process or logger name"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

# Topic -> (schema name, JSON schema), the shape McapLogSink takes.
FOXGLOVE_SCHEMAS: dict[str, tuple[str, JsonSchema]] = {
    "/tf": ("foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA),
    "/pose": ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
    "/log": ("foxglove.Log", LOG_SCHEMA),
}


def timestamp(stamp_ns: int) -> dict[str, int]:
    """Unix nanoseconds -> foxglove time {sec, nsec}; negative times are rejected."""
    if stamp_ns < 0:
        raise ValueError(f"timestamp must be >= 0 ns since the Unix epoch, got {stamp_ns}")
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(theta: float) -> dict[str, float]:
    """Rotation by theta (rad, counter-clockwise) about z, as a unit quaternion."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def frame_transform(
    stamp_ns: int,
    x: float,
    y: float,
    theta: float,
    parent_frame_id: str = "odom",
    child_frame_id: str = "base_link",
) -> dict[str, Any]:
    """The planar pose (x, y, theta) in odom as the transform odom -> base_link."""
    return {
        "timestamp": timestamp(stamp_ns),
        "parent_frame_id": parent_frame_id,
        "child_frame_id": child_frame_id,
        "translation": {"x": float(x), "y": float(y), "z": 0.0},
        "rotation": yaw_quaternion(theta),
    }


def pose_in_frame(
    stamp_ns: int, x: float, y: float, theta: float, frame_id: str = "odom"
) -> dict[str, Any]:
    """The planar pose (x, y, theta) as a foxglove.PoseInFrame in `frame_id`."""
    return {
        "timestamp": timestamp(stamp_ns),
        "frame_id": frame_id,
        "pose": {
            "position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": yaw_quaternion(theta),
        },
    }


def level_from_python(levelno: int) -> LogLevel:
    """A Python logging level number -> the nearest foxglove level at or below it."""
    if levelno >= logging.CRITICAL:
        return LogLevel.FATAL
    if levelno >= logging.ERROR:
        return LogLevel.ERROR
    if levelno >= logging.WARNING:
        return LogLevel.WARNING
    if levelno >= logging.INFO:
        return LogLevel.INFO
    if levelno >= logging.DEBUG:
        return LogLevel.DEBUG
    return LogLevel.UNKNOWN


def log_message(
    stamp_ns: int, level: int, message: str, name: str, file: str, line: int
) -> dict[str, Any]:
    """A foxglove.Log record; `level` is a foxglove LogLevel (0..5)."""
    return {
        "timestamp": timestamp(stamp_ns),
        "level": int(LogLevel(level)),
        "message": str(message),
        "name": str(name),
        "file": str(file),
        "line": max(0, int(line)),
    }
