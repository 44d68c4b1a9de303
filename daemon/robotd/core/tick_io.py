"""The values one control tick takes and gives: commands, :class:`TickInput`, :class:`TickOutput`.

Immutable values with an exact JSON form (``to_dict`` / ``from_dict``): floats survive
``json.dumps`` bit for bit and non-finite values are written as strings, so a logged tick
replays identically (``robotctl recompute``). :mod:`robotd.core.controller` re-exports them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal, NamedTuple

from robotd.core.params import ControllerParams

Mode = Literal["stop", "link_down", "tuning", "goal", "velocity", "idle"]


# --- float <-> JSON: exact, and non-finite values survive as strings (JSON has no NaN) --------

_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def _enc(x: float) -> float | str:
    if math.isfinite(x):
        return x
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def _dec(x: float | int | str) -> float:
    if isinstance(x, str):
        try:
            return _NONFINITE[x]
        except KeyError:
            raise ValueError(f"not a number: {x!r}") from None
    if isinstance(x, bool):
        raise ValueError(f"not a number: {x!r}")
    return float(x)


def all_finite(*values: object) -> bool:
    """All real numbers (bools are not) and finite; never raises on odd types."""
    return all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values
    )


# --- inputs ---------------------------------------------------------------------------------

_U32 = 1 << 32


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One telemetry sample: MCU time (uint32 us) and cumulative encoder counts (int32)."""

    mcu_us: int
    left: int
    right: int

    def __post_init__(self) -> None:
        for name in ("mcu_us", "left", "right"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"Telemetry.{name} must be an int, got {value!r}")
        if not 0 <= self.mcu_us < 1 << 32:
            raise ValueError(f"Telemetry.mcu_us must be a uint32, got {self.mcu_us!r}")
        for name in ("left", "right"):
            if not -(1 << 31) <= getattr(self, name) < 1 << 31:
                raise ValueError(f"Telemetry.{name} must be an int32, got {getattr(self, name)!r}")


class CmdVel(NamedTuple):
    """Desired body velocity (m/s, rad/s), received at host monotonic time ``t``."""

    linear: float
    angular: float
    t: float


class Goal(NamedTuple):
    """Go to (x, y) in the odom frame, and to heading ``theta`` unless None."""

    x: float
    y: float
    theta: float | None
    t: float


class Stop(NamedTuple):
    """Stop now, drop the goal; held until a new cmd_vel or goal."""

    t: float


class Tune(NamedTuple):
    """Run one tuning experiment on one wheel; the other wheel is held at 0 (the robot pivots).

    ``experiment``:

    - ``"step"``: a step of the wheel's speed target from 0 to ``target`` under the wheel's
      own PID (as configured): the step response of the table of gain effects;
    - ``"relay"``: relay feedback (Astrom-Hagglund): PWM = bias + amplitude while the speed
      is below ``target`` (by more than ``hysteresis``), bias - amplitude while above; ``bias``
      defaults to the wheel's feedforward at ``target`` (its operating point);
    - ``"ultimate"``: the course's experiment, P-only control with gain ``kp`` (Ti = inf,
      Td = 0); the wheel's feedforward is kept, it only sets the operating point. The first
      quarter of ``duration`` (phase ``settle``) brings the wheel to ``ULTIMATE_START`` x
      ``target`` under its own PID; then (phase ``trial``) P-only control takes over with a
      step to ``target``: a kick small enough to stay in the motor's linear range.

    ``amplitude`` (PWM) bounds what the experiment may do: the relay swings bias +- amplitude;
    step and ultimate never command |PWM| > amplitude. ``duration`` (s of controller time)
    ends it. ``target`` in rad/s, non-zero, forward positive. ``t``: host time of arrival.
    """

    wheel: str
    experiment: str
    target: float
    amplitude: float
    duration: float
    t: float
    kp: float | None = None
    hysteresis: float = 0.0
    bias: float | None = None


class TuneAlive(NamedTuple):
    """The client of the running experiment is still there (a keep-alive): without one for
    ``ControllerParams.tune_deadman`` seconds the experiment is aborted, as a cmd_vel stream
    that stops coming. It never starts one, and once none runs it changes nothing."""

    t: float


ULTIMATE_START = 0.8
"""ultimate: the settle phase runs the wheel at this fraction of the target."""
ULTIMATE_SETTLE = 0.25
"""ultimate: the fraction of the duration spent settling."""

Command = CmdVel | Goal | Stop | Tune | TuneAlive


def _opt_enc(x: float | None) -> float | str | None:
    return None if x is None else _enc(x)


def _opt_dec(x: float | int | str | None) -> float | None:
    return None if x is None else _dec(x)


_KINDS: dict[type, str] = {CmdVel: "cmd_vel", Goal: "goal", Stop: "stop", Tune: "tune",
                           TuneAlive: "tune/alive"}


def command_kind(c: Command) -> str:
    """Its name in the log and on the bus: ``cmd_vel``, ``goal``, ``stop``, ``tune``,
    ``tune/alive``."""
    return _KINDS[type(c)]


def _command_to_dict(c: Command) -> dict[str, Any]:
    if isinstance(c, CmdVel):
        return {
            "kind": command_kind(c),
            "linear": _enc(c.linear),
            "angular": _enc(c.angular),
            "t": _enc(c.t),
        }
    if isinstance(c, Goal):
        theta = None if c.theta is None else _enc(c.theta)
        return {"kind": command_kind(c), "x": _enc(c.x), "y": _enc(c.y), "theta": theta,
                "t": _enc(c.t)}
    if isinstance(c, Tune):
        return {
            "kind": command_kind(c),
            "wheel": c.wheel,
            "experiment": c.experiment,
            "target": _enc(c.target),
            "amplitude": _enc(c.amplitude),
            "duration": _enc(c.duration),
            "t": _enc(c.t),
            "kp": _opt_enc(c.kp),
            "hysteresis": _enc(c.hysteresis),
            "bias": _opt_enc(c.bias),
        }
    return {"kind": command_kind(c), "t": _enc(c.t)}


def _command_from_dict(d: Mapping[str, Any]) -> Command:
    kind = d.get("kind")
    if kind == "cmd_vel":
        return CmdVel(_dec(d["linear"]), _dec(d["angular"]), _dec(d["t"]))
    if kind == "goal":
        theta = d.get("theta")
        return Goal(
            _dec(d["x"]), _dec(d["y"]), None if theta is None else _dec(theta), _dec(d["t"])
        )
    if kind == "stop":
        return Stop(_dec(d["t"]))
    if kind == "tune/alive":
        return TuneAlive(_dec(d["t"]))
    if kind == "tune":
        return Tune(
            wheel=d["wheel"],
            experiment=d["experiment"],
            target=_dec(d["target"]),
            amplitude=_dec(d["amplitude"]),
            duration=_dec(d["duration"]),
            t=_dec(d["t"]),
            kp=_opt_dec(d.get("kp")),
            hysteresis=_dec(d.get("hysteresis", 0.0)),
            bias=_opt_dec(d.get("bias")),
        )
    raise ValueError(f"unknown command kind {kind!r}")


@dataclass(frozen=True, slots=True)
class TickInput:
    """Everything one tick depends on besides the controller's state.

    ``telemetry``: the newest sample received since the previous tick, None if none arrived.
    ``earlier``: the other samples received since the previous tick, oldest first (a
    TelemetryBatch carries several per frame): odometry integrates every one of them.
    ``commands``: every command received since the previous tick, in arrival order.
    ``params``: a parameter change to apply (bumplessly) at this tick, or None.
    ``firmware_applying``: the link's verdict from the device's own telemetry that the
    firmware applies the host's motor commands (False: lost or garbled on the way).
    ``epoch``: device reboots the link has seen so far; a change means the MCU restarted and
    its counts began again at 0 (compared, not flagged, so a sample the tick missed is no loss).
    Logs written before these fields existed read back with the defaults.
    """

    now: float
    telemetry: Telemetry | None = None
    link_up: bool = True
    commands: tuple[Command, ...] = ()
    params: ControllerParams | None = None
    firmware_applying: bool = True
    epoch: int = 0
    earlier: tuple[Telemetry, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.now, int | float) or not math.isfinite(self.now):
            raise ValueError(f"TickInput.now must be a finite number, got {self.now!r}")
        object.__setattr__(self, "commands", tuple(self.commands))
        object.__setattr__(self, "earlier", tuple(self.earlier))
        if self.earlier and self.telemetry is None:
            raise ValueError("TickInput.earlier needs the newest sample in telemetry")
        if not all(isinstance(e, Telemetry) for e in self.earlier):
            raise ValueError("TickInput.earlier must hold Telemetry samples")
        if not all(isinstance(c, CmdVel | Goal | Stop | Tune | TuneAlive) for c in self.commands):
            # a record is a tuple itself: one command passed alone would become its fields
            raise ValueError(
                "TickInput.commands must hold commands (CmdVel, Goal, Stop, Tune, TuneAlive)")
        if isinstance(self.epoch, bool) or not isinstance(self.epoch, int) or self.epoch < 0:
            raise ValueError(f"TickInput.epoch must be an int >= 0, got {self.epoch!r}")

    def to_dict(self) -> dict[str, Any]:
        tel = self.telemetry
        return {
            "now": self.now,
            "telemetry": None
            if tel is None
            else {"mcu_us": tel.mcu_us, "left": tel.left, "right": tel.right},
            "earlier": _steps_back(tel, self.earlier),
            "link_up": self.link_up,
            "commands": [_command_to_dict(c) for c in self.commands],
            "params": None if self.params is None else self.params.model_dump(mode="json"),
            "firmware_applying": self.firmware_applying,
            "epoch": self.epoch,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TickInput:
        tel = d.get("telemetry")
        params = d.get("params")
        return cls(
            now=_dec(d["now"]),
            telemetry=None if tel is None else Telemetry(tel["mcu_us"], tel["left"], tel["right"]),
            earlier=_samples_from_steps(tel, d.get("earlier", [])),
            link_up=bool(d.get("link_up", True)),
            commands=tuple(_command_from_dict(c) for c in d.get("commands", ())),
            params=None if params is None else ControllerParams.model_validate(params),
            firmware_applying=bool(d.get("firmware_applying", True)),
            epoch=d.get("epoch", 0),
        )


def _steps_back(newest: Telemetry | None, earlier: tuple[Telemetry, ...]) -> list[list[int]]:
    """``earlier`` as steps back in time from ``newest``, newest first: [dt_us, d_left,
    d_right] each (the wire's TelemetryBatch layout). Exact, and small numbers compress: a
    step is mostly [20000, a few counts, a few counts]."""
    steps, newer = [], newest
    for e in reversed(earlier):
        assert newer is not None  # __post_init__: no earlier samples without the newest
        steps.append([(newer.mcu_us - e.mcu_us) % _U32, newer.left - e.left, newer.right - e.right])
        newer = e
    return steps


def _samples_from_steps(newest: Any, steps: Any) -> tuple[Telemetry, ...]:
    if not isinstance(steps, list) or (steps and not isinstance(newest, Mapping)):
        raise ValueError(f"earlier must be a list of steps after a telemetry, got {steps!r}")
    samples = []
    us, left, right = (newest["mcu_us"], newest["left"], newest["right"]) if steps else (0, 0, 0)
    for step in steps:
        if (not isinstance(step, list) or len(step) != 3
                or not all(type(v) is int for v in step)):
            raise ValueError(f"an earlier step must be [dt_us, d_left, d_right], got {step!r}")
        us, left, right = (us - step[0]) % _U32, left - step[1], right - step[2]
        samples.append(Telemetry(us, left, right))
    return tuple(reversed(samples))


# --- outputs --------------------------------------------------------------------------------


class Event(NamedTuple):
    """Something worth telling: ``kind`` (goal_reached, goal_aborted, rejected, ...), detail.
    ``command``: the index in ``TickInput.commands`` of the command it answers (accepted,
    rejected, or what it preempted or stopped), so the shell can name its sender; None for
    what the tick saw by itself (a goal reached, the link, a fault)."""

    kind: str
    detail: str = ""
    command: int | None = None


class WheelOutput(NamedTuple):
    """One wheel this tick, in the robot's frame (forward positive, after the invert flag):
    counts, target and measured rad/s, PID terms and PWM. ``TickOutput.pwm_left/right`` are
    what goes to the MCU's channels 0 and 1 (after the geometry's invert and wiring keys)."""

    counts: int
    target: float
    measured: float
    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    ff: float = 0.0
    pwm: int = 0
    saturated: bool = False
    """The PID output was cut by its limits (+-pwm_max): the wheel cannot do more."""


class GoalStatus(NamedTuple):
    x: float
    y: float
    theta: float | None
    distance: float
    heading_error: float | None


class TuneStatus(NamedTuple):
    """The running experiment, in every tick's output while the mode is ``tuning``."""

    experiment: str
    wheel: str
    phase: str
    """``step``, ``relay``, or for ultimate ``settle`` then ``trial``."""
    target: float
    """rad/s: the experiment's target (the wheel's target this tick is in WheelOutput)."""
    amplitude: float
    duration: float
    elapsed: float
    """Controller time since the experiment started, s (0 at its first tick)."""
    kp: float | None
    """ultimate: the P gain under trial."""
    bias: float | None
    """relay: the PWM the relay swings around."""
    relay: int
    """relay: +1 while the output is high, -1 while low (0 for the other experiments)."""


class TickOutput(NamedTuple):
    """The motor command and everything the tick knows (published on odom/wheels, logged)."""

    now: float
    pwm_left: int
    pwm_right: int
    mode: Mode
    x: float
    y: float
    theta: float
    v: float
    """Measured body velocity, m/s."""
    w: float
    """Measured body angular velocity, rad/s."""
    cmd_v: float
    """Requested v of the active mode, before limits."""
    cmd_w: float
    limited_v: float
    """v after the limiter: what the wheels are asked for."""
    limited_w: float
    left: WheelOutput
    right: WheelOutput
    events: tuple[Event, ...]
    goal: GoalStatus | None
    dt: float
    """Seconds used by the PIDs and the limiter this tick."""
    tune: TuneStatus | None = None
    """The tuning experiment, while the mode is ``tuning``."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (tuples as lists): what the log holds, without a JSON round trip."""
        return _plain(self)  # type: ignore[no-any-return]


_SCALARS = frozenset({float, int, bool, str, type(None)})


@cache
def _field_names(cls: type) -> tuple[str, ...] | None:
    """A record's (NamedTuple's) field names, or None for any other type (cached per type)."""
    return cls._fields if issubclass(cls, tuple) and cls is not tuple else None  # type: ignore[attr-defined]


def _plain(value: Any) -> Any:
    """Records (NamedTuples) -> dicts, tuples -> lists, recursively (`_asdict` is not
    recursive, and JSON gives tuples back as lists)."""
    cls = type(value)
    if cls in _SCALARS:
        return value
    names = _field_names(cls)
    if names is not None:
        return {name: _plain(getattr(value, name)) for name in names}
    if cls is tuple or cls is list:
        return [_plain(v) for v in value]
    return value
