"""The bus contract in one table: every key under ``robot/<name>/``, its direction and model.

The daemon declares its subscribers, queryables and publishers from :data:`KEYS`; ``robotctl``,
the docs and the drift test (``schemas/``) read the same table. JSON Schemas of every payload
come from here too (:func:`json_schemas`, :func:`log_schemas`). The table names each payload's
model, and only those functions import the models: the daemon needs the key names alone, and
its log carries the schemas as ``schemas/generate.py`` wrote them (:mod:`robotd.logs.schemas`).
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

from pydantic import BaseModel

Direction = Literal["in", "out", "query", "liveliness"]


class Key(NamedTuple):
    name: str
    """Short key under ``robot/<name>/``."""
    direction: Direction
    model: str | None
    """The payload's model, by name (:func:`model`; for a query: the reply); None where any
    payload is accepted."""
    description: str
    request: str | None = None
    """For a query: the model of a get that asks for something (None: plain get)."""


KEYS: tuple[Key, ...] = (
    Key("cmd_vel", "in", "CmdVel", "desired body velocity; a deadman: stops after cmd_timeout"),
    Key("goal", "in", "Goal", "go to a pose in the odom frame (theta optional)"),
    Key("stop", "in", None, "any payload: stop now, drop the goal (soft: cleared by the next "
        "command)"),
    Key("estop", "in", "EstopRequest", "any payload: latch the emergency stop"),
    Key("release", "in", "EstopRequest", "release the latch; the robot waits for a new command"),
    Key("tune", "in", "TuneRequest", "run one tuning experiment on one wheel"),
    Key("tune/alive", "in", None, "any payload: the running experiment's client is still "
        "there; none for tune_deadman (1 s) aborts it"),
    Key("odom", "out", "Odom", "pose and body velocity, every tick"),
    Key("wheels", "out", "Wheels", "per-wheel counts, targets, PID terms, PWM, every tick"),
    Key("sim/truth", "out", "SimTruth", "--sim only: the simulated robot's true pose, every tick"),
    Key("status", "out", "Status", "health, 1 Hz (also a queryable)"),
    Key("events", "out", "Event", "rejected inputs, goals, link, faults, latch"),
    Key("config", "query", "ConfigReply", "the live config; a get with a payload changes it",
        request="ConfigChange"),
    Key("status", "query", "Status", "the current status, on demand"),
    Key("alive", "liveliness", None, "present while the daemon runs"),
)
"""Every key once per direction (``status`` is published at 1 Hz and answers queries)."""


ROBOT_NAME_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
"""A robot's name: one key chunk, no Zenoh wildcard or separator (``*``, ``$``, ``/``, ``?``,
``#`` would address other robots' keys or none)."""

# Bounds of a `tune` request, here (no models) so that robotctl checks its arguments against
# them before anything drives, without building the models at its start.
MAX_TUNE_TARGET = 100.0
"""rad/s: far beyond any wheel of this class (~21 rad/s at full PWM): a typo guard."""
MAX_TUNE_DURATION = 60.0
"""s an experiment runs at most."""
MAX_TUNE_HYSTERESIS = 10.0
"""rad/s: the relay's band at most."""


def names(direction: Direction) -> tuple[str, ...]:
    return tuple(k.name for k in KEYS if k.direction == direction)


INPUTS = names("in")
OUTPUTS = names("out")
QUERYABLES = names("query")

LOG_MODELS: dict[str, str] = {
    "/odom": "Odom",
    "/wheels": "Wheels",
    "/sim/truth": "SimTruth",
    "/status": "Status",
    "/events": "Event",
    "/cmd_vel": "CmdVel",
    "/goal": "Goal",
    "/stop": "StopRecord",
    "/estop": "EstopRequest",
    "/release": "EstopRequest",
    "/tune": "TuneRequest",
    "/serial/motor": "SerialMotor",
}
"""MCAP topic -> payload model name (``/tf`` and ``/log`` use Foxglove's schemas;
``/control/input`` and ``/config`` are the core's and config's dicts)."""


def model(name: str) -> type[BaseModel]:
    """The payload model called ``name``: an input's from :mod:`robotd.messages`, an output's
    from :mod:`robotd.output_messages` (imported here, on first use: the daemon itself needs
    only the key names)."""
    from robotd import messages, output_messages

    for module in (messages, output_messages):
        found = vars(module).get(name)
        if isinstance(found, type) and issubclass(found, BaseModel):
            return found
    raise KeyError(f"no payload model {name!r}")


def output_schema(payload: type[BaseModel]) -> dict[str, Any]:
    """The JSON Schema of a payload model (outputs as serialized, inputs as validated)."""
    from robotd.output_messages import OUTPUT

    mode = "serialization" if payload.model_config is OUTPUT else "validation"
    return payload.model_json_schema(mode=mode)


def json_schemas() -> dict[str, dict[str, Any]]:
    """Model name -> JSON Schema (draft 2020-12), for ``schemas/`` and MCAP channels."""
    names = {m for k in KEYS for m in (k.model, k.request) if m is not None}
    names |= set(LOG_MODELS.values()) | {"SerialTelemetry"}  # items of /control/input.serial
    return {name: output_schema(model(name)) for name in sorted(names)}


def log_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """MCAP topic -> (schema name, JSON Schema), the shape the MCAP sink takes: what
    ``schemas/generate.py`` writes for the daemon (:mod:`robotd.logs.schemas`)."""
    out = {topic: (f"robotd.{name}", output_schema(model(name)))
           for topic, name in LOG_MODELS.items()}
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
