"""The bus contract in one table: every key under ``robot/<name>/``, its direction and model.

The daemon declares its subscribers, queryables and publishers from :data:`KEYS`; ``robotctl``,
the docs and the drift test (``schemas/``) read the same table. JSON Schemas of every payload
come from here too (:func:`json_schemas`, :func:`log_schemas`).
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

from pydantic import BaseModel

from robotd.messages import (
    CmdVel,
    ConfigChange,
    ConfigReply,
    EstopRequest,
    Event,
    Goal,
    Odom,
    SerialMotor,
    SerialTelemetry,
    SimTruth,
    Status,
    StopRecord,
    TuneRequest,
    Wheels,
    output_schema,
)

Direction = Literal["in", "out", "query", "liveliness"]


class Key(NamedTuple):
    name: str
    """Short key under ``robot/<name>/``."""
    direction: Direction
    model: type[BaseModel] | None
    """The payload (for a query: the reply); None where any payload is accepted."""
    description: str
    request: type[BaseModel] | None = None
    """For a query: the payload of a get that asks for something (None: plain get)."""


KEYS: tuple[Key, ...] = (
    Key("cmd_vel", "in", CmdVel, "desired body velocity; a deadman: stops after cmd_timeout"),
    Key("goal", "in", Goal, "go to a pose in the odom frame (theta optional)"),
    Key("stop", "in", None, "any payload: stop now, drop the goal (soft: cleared by the next "
        "command)"),
    Key("estop", "in", EstopRequest, "any payload: latch the emergency stop"),
    Key("release", "in", EstopRequest, "release the latch; the robot waits for a new command"),
    Key("tune", "in", TuneRequest, "run one tuning experiment on one wheel"),
    Key("odom", "out", Odom, "pose and body velocity, every tick"),
    Key("wheels", "out", Wheels, "per-wheel counts, targets, PID terms, PWM, every tick"),
    Key("sim/truth", "out", SimTruth, "--sim only: the simulated robot's true pose, every tick"),
    Key("status", "out", Status, "health, 1 Hz (also a queryable)"),
    Key("events", "out", Event, "rejected inputs, goals, link, faults, latch"),
    Key("config", "query", ConfigReply, "the live config; a get with a payload changes it",
        request=ConfigChange),
    Key("status", "query", Status, "the current status, on demand"),
    Key("alive", "liveliness", None, "present while the daemon runs"),
)
"""Every key once per direction (``status`` is published at 1 Hz and answers queries)."""


def names(direction: Direction) -> tuple[str, ...]:
    return tuple(k.name for k in KEYS if k.direction == direction)


INPUTS = names("in")
OUTPUTS = names("out")
QUERYABLES = names("query")

LOG_MODELS: dict[str, type[BaseModel]] = {
    "/odom": Odom,
    "/wheels": Wheels,
    "/sim/truth": SimTruth,
    "/status": Status,
    "/events": Event,
    "/cmd_vel": CmdVel,
    "/goal": Goal,
    "/stop": StopRecord,
    "/estop": EstopRequest,
    "/release": EstopRequest,
    "/tune": TuneRequest,
    "/serial/motor": SerialMotor,
}
"""MCAP topic -> payload model (``/tf`` and ``/log`` use Foxglove's schemas;
``/control/input`` and ``/config`` are the core's and config's dicts)."""


def json_schemas() -> dict[str, dict[str, Any]]:
    """Model name -> JSON Schema (draft 2020-12), for ``schemas/`` and MCAP channels."""
    models = {m for k in KEYS for m in (k.model, k.request) if m is not None}
    models |= set(LOG_MODELS.values()) | {SerialTelemetry}  # items of /control/input.serial
    return {m.__name__: output_schema(m) for m in sorted(models, key=lambda m: m.__name__)}


def log_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """MCAP topic -> (schema name, JSON Schema), the shape the MCAP sink takes."""
    out = {topic: (f"robotd.{m.__name__}", output_schema(m)) for topic, m in LOG_MODELS.items()}
    free = {"type": "object"}
    out["/control/input"] = ("robotd.TickInput", {
        **free, "title": "TickInput",
        "description": "tick, core.controller.TickInput.to_dict(), and serial: the telemetry "
        "frames received since the previous tick (SerialTelemetry each)"})
    out["/control/state"] = ("robotd.ControlState", {**free, "title": "ControlState",
                             "description": "tick, params, Controller.export_state()"})
    out["/config"] = ("robotd.Config", {**free, "title": "Config",
                      "description": "revision, change (if any), whole config"})
    return out
