"""The controller's state: one frozen snapshot, and its exact JSON form (a versioned dict).

:class:`ControllerState` is everything :class:`~robotd.core.controller.Controller` remembers
between ticks. :func:`to_dict` writes it as plain JSON values: floats as themselves (so they
survive ``json.dumps`` bit for bit), ints as ints (a command given in ints replays as ints).
:func:`from_dict` reads it back and refuses, with a ValueError naming the field, a dict of
another schema version, with a missing or an extra key, or a value of the wrong type (every
number must be finite). A log stores this dict, so a run can be recomputed from any point
where it was written.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, get_args

from robotd.core.experiments import TUNE_EXPERIMENTS, WHEELS, TuneState, pid_params
from robotd.core.goto import GoalProgress
from robotd.core.limits import BodyLimiterState
from robotd.core.odometry import OdometryState, Pose
from robotd.core.pid import PidParams, PidState
from robotd.core.tick_io import CmdVel, Goal, Mode, Tune, _enc

__all__ = ["SCHEMA_VERSION", "ControllerState", "from_dict", "to_dict"]

SCHEMA_VERSION = 1
"""Bumped whenever the dict's layout or meaning changes incompatibly; other versions are
refused. Keys added since (``epoch``, ``goal_progress``, ``tune.alive``) may be missing, as in
older logs."""

MODES: tuple[str, ...] = get_args(Mode)
_U32 = 1 << 32
_I32 = 1 << 31


class ControllerState(NamedTuple):
    """A snapshot of everything the controller remembers (for logging, inspection, restore)."""

    mode: Mode
    odometry: OdometryState
    pid_left: PidState
    pid_right: PidState
    limiter: BodyLimiterState
    velocity: CmdVel | None
    goal: Goal | None
    goal_direction: int | None
    stopped: bool
    last_now: float | None
    last_telemetry_now: float | None
    link_ok: bool
    measured: tuple[float, float]
    counts: tuple[int, int]
    tune: TuneState | None = None
    epoch: int = 0
    """Device reboots seen (TickInput.epoch of the previous tick)."""
    goal_turning: bool = False
    """The go-to law's final turn on the spot (its hysteresis)."""
    goal_progress: GoalProgress | None = None
    """The goal's best errors so far and since when (its progress check)."""


# --- one value each way -------------------------------------------------------------------
# Every number the controller holds is finite (a PID step refuses to remember anything else),
# so a non-finite number is refused on the way in; on the way out _enc would still write one
# as valid JSON (a string) rather than as the NaN that json.dumps emits.


def _num_out(x: float) -> float | int | str:
    return x if type(x) is int else _enc(x)


def _a_float(x: object) -> bool:
    """A real number a float can hold (a JSON int may have hundreds of digits)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    try:
        float(x)
    except OverflowError:
        return False
    return True


def _num_in(x: object, path: str) -> float:
    """A finite number, kept an int when it is one (the tick's arithmetic sees the same)."""
    if not _a_float(x) or not math.isfinite(x):  # type: ignore[arg-type]
        raise ValueError(f"{path} must be a finite number, got {x!r}")
    return x  # type: ignore[return-value]


def _int_in(x: object, path: str, low: int, high: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError(f"{path} must be an integer, got {x!r}")
    if not low <= x < high:
        raise ValueError(f"{path} must be in [{low}, {high}), got {x!r}")
    return x


def _u32_in(x: object, path: str) -> int | None:
    return None if x is None else _int_in(x, path, 0, _U32)


def _int32_in(x: object, path: str) -> int:
    return _int_in(x, path, -_I32, _I32)


def _opt_num_in(x: object, path: str) -> float | None:
    return None if x is None else _num_in(x, path)


def _bool_in(x: object, path: str) -> bool:
    if not isinstance(x, bool):
        raise ValueError(f"{path} must be true or false, got {x!r}")
    return x


def _str_in(x: object, path: str) -> str:
    if not isinstance(x, str):
        raise ValueError(f"{path} must be a string, got {x!r}")
    return x


def _choice_in(x: object, path: str, choices: tuple[str, ...]) -> str:
    if x not in choices:
        raise ValueError(f"{path} must be one of {', '.join(choices)}, got {x!r}")
    return _str_in(x, path)


def _keys(d: object, path: str, keys: Mapping[str, object] | tuple[str, ...]) -> Mapping[str, Any]:
    """``d`` as a mapping with exactly ``keys``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{path} must be an object, got {d!r}")
    missing = [k for k in keys if k not in d]
    extra = [repr(k) for k in d if k not in keys]
    if missing:
        raise ValueError(f"{path}: missing key(s) {', '.join(missing)}")
    if extra:
        raise ValueError(f"{path}: unknown key(s) {', '.join(extra)}")
    return d


# --- flat records: field name -> kind -------------------------------------------------------

_OUT: dict[str, Callable[[Any], Any]] = {
    "num": _num_out,
    "num?": lambda x: None if x is None else _num_out(x),
    "u32?": lambda x: x,
    "str": str,
    "bool": bool,
}
_IN: dict[str, Callable[[object, str], Any]] = {
    "num": _num_in,
    "num?": _opt_num_in,
    "u32?": _u32_in,
    "str": _str_in,
    "bool": _bool_in,
}

_POSE = {"x": "num", "y": "num", "theta": "num"}
_PID_STATE = {
    "integral": "num",
    "prev_error": "num",
    "prev_measured": "num?",
    "d_filtered": "num?",
    "model_speed": "num?",
    "model_setpoint": "num?",
}
_PID_PARAMS = {
    "kp": "num",
    "ki": "num",
    "kd": "num",
    "output_min": "num?",
    "output_max": "num?",
    "anti_windup": "str",
    "tracking_time": "num?",
    "derivative_on": "str",
    "derivative_filter_tau": "num",
    "derivative_filter_n": "num?",
    "reference_tau": "num",
    "ff_static": "num",
    "ff_velocity": "num",
}
_CMD_VEL = {"linear": "num", "angular": "num", "t": "num"}
_GOAL = {"x": "num", "y": "num", "theta": "num?", "t": "num"}
_GOAL_PROGRESS = {"distance": "num", "heading_error": "num?", "since": "num"}
_TUNE = {
    "wheel": "str",
    "experiment": "str",
    "target": "num",
    "amplitude": "num",
    "duration": "num",
    "t": "num",
    "kp": "num?",
    "hysteresis": "num",
    "bias": "num?",
}
_ODOMETRY_SCALARS = {
    "last_left": "u32?",
    "last_right": "u32?",
    "last_us": "u32?",
    "ref_left": "u32?",
    "ref_right": "u32?",
    "ref_us": "u32?",
    "v": "num",
    "w": "num",
    "w_left": "num",
    "w_right": "num",
    "measured": "bool",
}


def _record_out(obj: object, spec: Mapping[str, str]) -> dict[str, Any]:
    return {name: _OUT[kind](getattr(obj, name)) for name, kind in spec.items()}


def _record_in(d: object, path: str, spec: Mapping[str, str]) -> dict[str, Any]:
    """The fields of a flat record, checked, as keyword arguments for its class."""
    m = _keys(d, path, spec)
    return {name: _IN[kind](m[name], f"{path}.{name}") for name, kind in spec.items()}


def _opt_record_out(obj: object | None, spec: Mapping[str, str]) -> dict[str, Any] | None:
    return None if obj is None else _record_out(obj, spec)


def _pair_in(x: object, path: str, item: Callable[[object, str], Any]) -> tuple[Any, Any]:
    if not isinstance(x, list | tuple) or len(x) != 2:
        raise ValueError(f"{path} must be a pair [left, right], got {x!r}")
    return item(x[0], f"{path}[0]"), item(x[1], f"{path}[1]")


# --- the records with structure -------------------------------------------------------------

_ODOMETRY_KEYS = ("pose", *_ODOMETRY_SCALARS)


def _odometry_out(o: OdometryState) -> dict[str, Any]:
    return {"pose": _record_out(o.pose, _POSE), **_record_out(o, _ODOMETRY_SCALARS)}


def _odometry_in(d: object, path: str) -> OdometryState:
    if isinstance(d, Mapping) and "measured" not in d:
        # written before: a speed counted as measured from the first sample on
        d = {**d, "measured": d.get("last_us") is not None}
    m = _keys(d, path, _ODOMETRY_KEYS)
    scalars = _record_in({k: m[k] for k in _ODOMETRY_SCALARS}, path, _ODOMETRY_SCALARS)
    for group in (("last_left", "last_right", "last_us"), ("ref_left", "ref_right", "ref_us")):
        if len({scalars[k] is None for k in group}) != 1:
            raise ValueError(f"{path}: {', '.join(group)} must be all null or all integers")
    if (scalars["last_us"] is None) != (scalars["ref_us"] is None):
        raise ValueError(f"{path}: last_* and ref_* must be both null or both set")
    if scalars["measured"] and scalars["last_us"] is None:
        raise ValueError(f"{path}: measured speeds without a sample (last_* null)")
    return OdometryState(pose=Pose(**_record_in(m["pose"], f"{path}.pose", _POSE)), **scalars)


_LIMITER_KEYS = ("last", "second_to_last")


def _limiter_in(d: object, path: str) -> BodyLimiterState:
    m = _keys(d, path, _LIMITER_KEYS)
    return BodyLimiterState(*(_pair_in(m[k], f"{path}.{k}", _num_in) for k in _LIMITER_KEYS))


def _pid_state_in(d: object, path: str) -> PidState | None:
    return None if d is None else PidState(**_record_in(d, path, _PID_STATE))


_TUNE_KEYS = ("command", "start", "bias", "wheel_pid", "pid", "relay_output", "settle", "alive")
_TUNE_KEYS_BEFORE_ALIVE = _TUNE_KEYS[:-1]  # states logged before the experiment's deadman


def _tune_out(t: TuneState) -> dict[str, Any]:
    return {
        "command": _record_out(t.command, _TUNE),
        "start": _num_out(t.start),
        "bias": _num_out(t.bias),
        "wheel_pid": _record_out(t.wheel_pid, _PID_PARAMS),
        "pid": _opt_record_out(t.pid, _PID_STATE),
        "relay_output": _num_out(t.relay_output),
        "settle": _opt_record_out(t.settle, _PID_STATE),
        "alive": _num_out(t.start if t.alive is None else t.alive),
    }


def _tune_in(d: object, path: str) -> TuneState:
    old = isinstance(d, Mapping) and "alive" not in d
    m = _keys(d, path, _TUNE_KEYS_BEFORE_ALIVE if old else _TUNE_KEYS)
    command = Tune(**_record_in(m["command"], f"{path}.command", _TUNE))
    _choice_in(command.wheel, f"{path}.command.wheel", WHEELS)
    _choice_in(command.experiment, f"{path}.command.experiment", TUNE_EXPERIMENTS)
    for name in ("amplitude", "duration"):
        if not getattr(command, name) > 0:
            raise ValueError(f"{path}.command.{name} must be > 0, got {getattr(command, name)!r}")
    if command.experiment == "ultimate" and (command.kp is None or not command.kp > 0):
        raise ValueError(f"{path}.command.kp must be > 0 for ultimate, got {command.kp!r}")
    pid = _pid_state_in(m["pid"], f"{path}.pid")
    settle = _pid_state_in(m["settle"], f"{path}.settle")
    # which PIDs a run holds follows from its experiment (see experiments.pid_params)
    for name, value, wanted in (
        ("pid", pid, command.experiment != "relay"),
        ("settle", settle, command.experiment == "ultimate"),
    ):
        if (value is not None) != wanted:
            must = "an object" if wanted else "null"
            raise ValueError(f"{path}.{name} must be {must} in a {command.experiment!r} run")
    fields_ = _record_in(m["wheel_pid"], f"{path}.wheel_pid", _PID_PARAMS)
    try:
        wheel_pid = PidParams(**fields_)
    except ValueError as exc:  # pydantic's ValidationError names the field
        raise ValueError(f"{path}.wheel_pid: {exc}") from None
    try:
        pid_params(command, wheel_pid)
    except ValueError as exc:
        raise ValueError(f"{path}.command: no valid PID for this experiment: {exc}") from None
    return TuneState(
        command=command,
        start=_num_in(m["start"], f"{path}.start"),
        bias=_num_in(m["bias"], f"{path}.bias"),
        wheel_pid=wheel_pid,
        pid=pid,
        relay_output=_num_in(m["relay_output"], f"{path}.relay_output"),
        settle=settle,
        alive=None if old else _num_in(m["alive"], f"{path}.alive"),
    )


_TOP_KEYS = ("version", *ControllerState._fields)


def to_dict(s: ControllerState) -> dict[str, Any]:
    """The state as plain JSON values (json.dumps -> json.loads gives an equal dict)."""
    return {
        "version": SCHEMA_VERSION,
        "mode": s.mode,
        "odometry": _odometry_out(s.odometry),
        "pid_left": _record_out(s.pid_left, _PID_STATE),
        "pid_right": _record_out(s.pid_right, _PID_STATE),
        "limiter": {
            "last": [_num_out(x) for x in s.limiter.last],
            "second_to_last": [_num_out(x) for x in s.limiter.second_to_last],
        },
        "velocity": _opt_record_out(s.velocity, _CMD_VEL),
        "goal": _opt_record_out(s.goal, _GOAL),
        "goal_direction": s.goal_direction,
        "stopped": s.stopped,
        "last_now": None if s.last_now is None else _num_out(s.last_now),
        "last_telemetry_now": None
        if s.last_telemetry_now is None
        else _num_out(s.last_telemetry_now),
        "link_ok": s.link_ok,
        "measured": [_num_out(x) for x in s.measured],
        "counts": list(s.counts),
        "tune": None if s.tune is None else _tune_out(s.tune),
        "epoch": s.epoch,
        "goal_turning": s.goal_turning,
        "goal_progress": _opt_record_out(s.goal_progress, _GOAL_PROGRESS),
    }


def from_dict(d: Mapping[str, Any]) -> ControllerState:
    """Read :func:`to_dict`'s form back; ValueError naming the field for anything else."""
    try:
        return _from_dict(d)
    except ValueError as exc:  # pydantic's ValidationError and the dataclasses' checks too
        raise ValueError(f"controller state: {exc}") from None


def _from_dict(d: object) -> ControllerState:
    if not isinstance(d, Mapping):
        raise ValueError(f"must be an object, got {type(d).__name__}")
    if "version" not in d:
        raise ValueError("missing key(s) version: not a controller state")
    version = d["version"]
    if type(version) is not int or version != SCHEMA_VERSION:
        raise ValueError(f"schema version {version!r} is not {SCHEMA_VERSION} (this robotd's)")
    if "epoch" not in d:  # written before reboots were tracked: none seen
        d = {**d, "epoch": 0}
    if "goal_progress" not in d:  # written before goals had a progress check: from now on
        d = {**d, "goal_progress": None}
    m = _keys(d, "state", _TOP_KEYS)
    epoch = m["epoch"]
    if type(epoch) is not int or epoch < 0:
        raise ValueError(f"state.epoch must be an int >= 0, got {epoch!r}")
    direction = m["goal_direction"]
    if direction not in (None, 1, -1) or isinstance(direction, bool | float):
        raise ValueError(f"state.goal_direction must be null, 1 or -1, got {direction!r}")
    return ControllerState(
        mode=_choice_in(m["mode"], "state.mode", MODES),  # type: ignore[arg-type]
        odometry=_odometry_in(m["odometry"], "state.odometry"),
        pid_left=PidState(**_record_in(m["pid_left"], "state.pid_left", _PID_STATE)),
        pid_right=PidState(**_record_in(m["pid_right"], "state.pid_right", _PID_STATE)),
        limiter=_limiter_in(m["limiter"], "state.limiter"),
        velocity=None
        if m["velocity"] is None
        else CmdVel(**_record_in(m["velocity"], "state.velocity", _CMD_VEL)),
        goal=None if m["goal"] is None else Goal(**_record_in(m["goal"], "state.goal", _GOAL)),
        goal_direction=direction,
        stopped=_bool_in(m["stopped"], "state.stopped"),
        last_now=_opt_num_in(m["last_now"], "state.last_now"),
        last_telemetry_now=_opt_num_in(m["last_telemetry_now"], "state.last_telemetry_now"),
        link_ok=_bool_in(m["link_ok"], "state.link_ok"),
        measured=_pair_in(m["measured"], "state.measured", _num_in),
        counts=_pair_in(m["counts"], "state.counts", _int32_in),
        tune=None if m["tune"] is None else _tune_in(m["tune"], "state.tune"),
        epoch=epoch,
        goal_turning=_bool_in(m["goal_turning"], "state.goal_turning"),
        goal_progress=None if m["goal_progress"] is None else GoalProgress(
            **_record_in(m["goal_progress"], "state.goal_progress", _GOAL_PROGRESS)),
    )
