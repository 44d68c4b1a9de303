"""Foxglove: the well-known schemas the MCAP log uses (``schemas``, pure) and the live
WebSocket server (``server``, imported only with ``--foxglove``: it loads foxglove-sdk).

The schema builders are re-exported here, so ``from robotd.foxglove import frame_transform``
costs no SDK import.
"""

from robotd.foxglove.schemas import (
    FOXGLOVE_SCHEMAS,
    FRAME_TRANSFORM_SCHEMA,
    LOG_SCHEMA,
    POSE_IN_FRAME_SCHEMA,
    JsonSchema,
    LogLevel,
    frame_transform,
    level_from_python,
    log_message,
    pose_in_frame,
    timestamp,
    yaw_quaternion,
)

__all__ = [
    "FOXGLOVE_SCHEMAS",
    "FRAME_TRANSFORM_SCHEMA",
    "LOG_SCHEMA",
    "POSE_IN_FRAME_SCHEMA",
    "JsonSchema",
    "LogLevel",
    "frame_transform",
    "level_from_python",
    "log_message",
    "pose_in_frame",
    "timestamp",
    "yaw_quaternion",
]
