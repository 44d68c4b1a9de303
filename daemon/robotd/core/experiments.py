"""The tuning experiments the controller runs on one wheel: step, relay and P-only "ultimate".

A :class:`~robotd.core.tick_io.Tune` command asks for one; :func:`tune_problem` says why it
cannot run (None when it can), :func:`start` begins it, and :meth:`TuneRun.step` gives the
experiment's PWM for its wheel each tick, never beyond its amplitude limit. The controller
holds the other wheel at 0 rad/s, ends the run at its duration and aborts it on stop, link
down, a cmd_vel, a goal, another tune, or its client's silence (no
:class:`~robotd.core.tick_io.TuneAlive` for ``tune_deadman`` s: its deadman); analysing the
recorded response is :mod:`robotd.core.tuning`'s job.

A run keeps the wheel's PID parameters of the tick it started: a parameter change during the
experiment applies to the wheel PIDs, not to the experiment under way.

The ``spin`` experiment is the wiring check's: ONE wheel at a fixed PWM (``amplitude``, at most
half of pwm_max, in the sign of ``target``), open loop, the other at PWM 0 (the controller holds
no speed loop on it), so that a motor or encoder wired backwards cannot make a loop run away. It
is refused while a goal or a non-zero cmd_vel runs (:func:`spin_busy`), and aborted as soon as
either wheel turns faster than ``|target|`` (:meth:`TuneRun.overspeed`); however it ends, the
controller then holds PWM 0 as after a stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

from robotd.core.params import ControllerParams
from robotd.core.pid import MAX_GAIN, Pid, PidParams, PidState
from robotd.core.relay import relay_feedback
from robotd.core.tick_io import (
    ULTIMATE_SETTLE,
    ULTIMATE_START,
    CmdVel,
    Tune,
    TuneStatus,
    WheelOutput,
    all_finite,
)

__all__ = [
    "DEADMAN_ABORT",
    "TUNE_EXPERIMENTS",
    "WHEELS",
    "Side",
    "TuneRun",
    "TuneState",
    "pid_params",
    "spin_busy",
    "start",
    "tune_problem",
]

Side = Literal["left", "right"]
TUNE_EXPERIMENTS = ("step", "relay", "ultimate", "spin")
SPIN_MAX_PWM_FRACTION = 0.5
"""spin is open loop: its PWM stays at or below this fraction of pwm_max."""
WHEELS: tuple[Side, Side] = ("left", "right")
DEADMAN_ABORT = "no keep-alive from its client"
"""How a ``tune_aborted`` reason begins when the experiment's deadman ended it (``robotctl``
reads it to say where the keep-alives it sent may have gone)."""
WRONG_WAY_MIN = 1.0
"""rad/s: below this a wheel's reading against its target is noise (a count a tick), not a
wheel turning the wrong way."""


def side_of(c: Tune) -> Side:
    """The wheel of a Tune already checked by :func:`tune_problem`."""
    return "left" if c.wheel == "left" else "right"


def feedforward(pid: PidParams, target: float) -> float:
    """The PID's feedforward at ``target``: the PWM of the wheel's operating point."""
    return pid.ff_static * ((target > 0) - (target < 0)) + pid.ff_velocity * target


def tune_problem(params: ControllerParams, c: Tune) -> str | None:
    """Why this Tune cannot run (None when it can); never raises on odd field types."""
    p = params
    if c.wheel not in WHEELS:
        return f"wheel must be 'left' or 'right', got {c.wheel!r}"
    if c.experiment not in TUNE_EXPERIMENTS:
        return f"experiment must be one of {', '.join(TUNE_EXPERIMENTS)}, got {c.experiment!r}"
    for name in ("target", "amplitude", "duration", "t", "hysteresis"):
        if not all_finite(getattr(c, name)):
            return f"{name} must be a finite number, got {getattr(c, name)!r}"
    for name in ("kp", "bias"):
        value = getattr(c, name)
        if value is not None and not all_finite(value):
            return f"{name} must be a finite number, got {value!r}"
    if c.target == 0.0:
        return "target must be a non-zero wheel speed (rad/s)"
    if p.max_wheel_speed is not None and abs(c.target) > p.max_wheel_speed:
        return f"target {c.target!r} is beyond max_wheel_speed {p.max_wheel_speed!r}"
    if not 0.0 < c.amplitude <= p.pwm_max:
        return f"amplitude must be in (0, pwm_max={p.pwm_max}], got {c.amplitude!r}"
    if c.duration <= 0.0:
        return f"duration must be > 0 s, got {c.duration!r}"
    if c.hysteresis < 0.0:
        return f"hysteresis must be >= 0, got {c.hysteresis!r}"
    if c.experiment == "spin" and c.amplitude > SPIN_MAX_PWM_FRACTION * p.pwm_max:
        return (
            f"spin amplitude must be <= {SPIN_MAX_PWM_FRACTION} * pwm_max = "
            f"{SPIN_MAX_PWM_FRACTION * p.pwm_max!r}, got {c.amplitude!r}"
        )
    if c.experiment == "ultimate" and (c.kp is None or c.kp <= 0.0):
        return f"kp must be > 0 for the ultimate experiment, got {c.kp!r}"
    if c.experiment == "ultimate" and c.kp > MAX_GAIN:  # its P-only PID could not be built
        return f"kp must be <= {MAX_GAIN:g} for the ultimate experiment, got {c.kp!r}"
    if c.experiment == "relay":
        wheel = p.pid_left if c.wheel == "left" else p.pid_right
        bias = feedforward(wheel, c.target) if c.bias is None else c.bias
        if abs(bias) + c.amplitude > p.pwm_max:
            return f"bias {bias!r} +- amplitude {c.amplitude!r} is beyond pwm_max {p.pwm_max}"
    return None


def spin_busy(c: Tune, goal_active: bool, velocity: CmdVel | None) -> str | None:
    """A wiring check never preempts driving: why this spin is refused (None: it is not)."""
    if c.experiment != "spin":
        return None
    if goal_active:
        return "spin refused while a goal is active"
    if velocity is not None and (velocity.linear != 0.0 or velocity.angular != 0.0):
        return "spin refused while a velocity command (teleop) is active"
    return None


class TuneState(NamedTuple):
    """Everything a running experiment remembers (for logging, inspection and restore)."""

    command: Tune
    start: float
    """TickInput.now of its first tick."""
    bias: float
    """relay: the PWM it swings around (0 for the other experiments)."""
    wheel_pid: PidParams
    """The wheel's PID parameters (``ControllerParams.wheel_pid``) when the run started."""
    pid: PidState | None
    """step / ultimate: the experiment's own PID state."""
    relay_output: float
    """relay: the relay's output of the last tick (the bias before the first)."""
    settle: PidState | None
    """ultimate: the settle phase's PID state."""
    alive: float | None = None
    """TickInput.now of the tick that took its client's last keep-alive (None: its start)."""


def pid_params(c: Tune, wheel_pid: PidParams) -> tuple[PidParams | None, PidParams | None]:
    """(the experiment's PID, the ultimate settle phase's PID) parameters; ValueError if the
    command's amplitude or kp make invalid PID parameters."""
    limit = float(c.amplitude)
    own = wheel_pid.model_copy(update={"output_min": -limit, "output_max": limit})
    if c.experiment == "step":
        return own, None
    if c.experiment == "ultimate":
        # the course's experiment settles on the bare PI: no reference model lagging the start
        # of the P-only trial
        own = own.model_copy(update={"reference_tau": 0.0})
        assert c.kp is not None
        p_only = PidParams(
            kp=c.kp,
            ff_static=wheel_pid.ff_static,
            ff_velocity=wheel_pid.ff_velocity,
            output_min=-limit,
            output_max=limit,
        )
        return p_only, own
    return None, None


@dataclass(slots=True)
class TuneRun:
    """A running experiment: its command, its PIDs (step, ultimate) or relay state."""

    command: Tune
    start: float
    bias: float
    wheel_pid: PidParams
    pid: Pid | None
    relay_output: float
    settle: Pid | None
    alive: float
    """TickInput.now of the tick that took its client's last keep-alive (its start at first):
    the controller aborts the run ``tune_deadman`` after it."""

    @classmethod
    def from_state(cls, state: TuneState) -> TuneRun:
        own, settle_params = pid_params(state.command, state.wheel_pid)
        pid = None if own is None else Pid(own, state.pid)
        settle = None if settle_params is None else Pid(settle_params, state.settle)
        alive = state.start if state.alive is None else state.alive
        return cls(state.command, state.start, state.bias, state.wheel_pid, pid,
                   state.relay_output, settle, alive)

    def snapshot(self) -> TuneState:
        pid = None if self.pid is None else self.pid.state
        settle = None if self.settle is None else self.settle.state
        return TuneState(self.command, self.start, self.bias, self.wheel_pid, pid,
                         self.relay_output, settle, self.alive)

    def over(self, now: float) -> bool:
        """The duration has run out at ``now``."""
        return now - self.start >= self.command.duration

    def overspeed(self, measured: tuple[float, float]) -> str | None:
        """Why it must stop now, if anything. spin: a wheel turns faster than its bound
        ``|target|`` (either wheel: with wrong wiring the one that turns may not be the one
        driven). step: the tuned wheel turns against its target, faster than the target (and
        :data:`WRONG_WAY_MIN` rad/s), which a step from rest under the wheel's own loop never
        does: a motor or an encoder wired backwards, whose loop drives it ever faster the
        wrong way (a step had run at full PWM and reported numbers). A relay's or an
        ultimate's oscillation may swing past zero: they run out their duration (bounded in
        PWM by their amplitude), and PWM 0 is held after any experiment."""
        bound = abs(self.command.target)
        if self.command.experiment == "spin":
            for side, speed in zip(WHEELS, measured, strict=True):
                if abs(speed) > bound:
                    return f"{side} wheel at {speed:.2f} rad/s, beyond the bound {bound!r} rad/s"
            return None
        if self.command.experiment != "step":
            return None
        speed = measured[WHEELS.index(self.command.wheel)]
        if speed * self.command.target < 0 and abs(speed) > max(bound, WRONG_WAY_MIN):
            return (f"{self.command.wheel} wheel at {speed:.2f} rad/s against its target "
                    f"{float(self.command.target)!r} rad/s: a motor or encoder wired backwards? "
                    "(robotctl check)")
        return None

    def describe(self) -> str:
        """The ``tune_started`` event's detail."""
        c = self.command
        # float(): the same text whether the numbers came as ints or via JSON
        return (
            f"{c.experiment} {c.wheel} target={float(c.target)!r} "
            f"amplitude={float(c.amplitude)!r} duration={float(c.duration)!r} "
            f"kp={None if c.kp is None else float(c.kp)!r} bias={self.bias!r}"
        )

    def step(
        self, now: float, counts: int, measured: float, dt: float, pwm_max: int
    ) -> tuple[WheelOutput, TuneStatus]:
        """The experiment's PWM for its wheel this tick (within its amplitude limit)."""
        c = self.command
        elapsed = now - self.start
        relay = 0
        phase = c.experiment
        if c.experiment == "spin":
            # open loop, in the direction of target; no PID that a wrong wiring could run away
            pwm = (1 if c.target > 0 else -1) * min(pwm_max, math.floor(c.amplitude))
            wheel = WheelOutput(counts, 0.0, measured, ff=float(pwm), pwm=pwm)
        elif self.pid is not None:
            pid, target = self.pid, float(c.target)
            if self.settle is not None:
                phase = "trial"
                if elapsed < ULTIMATE_SETTLE * c.duration:
                    phase, pid, target = "settle", self.settle, ULTIMATE_START * c.target
            out = pid.step(target, measured, dt)
            cap = min(pwm_max, math.floor(c.amplitude))
            pwm = 0 if not math.isfinite(out.output) else max(-cap, min(cap, round(out.output)))
            wheel = WheelOutput(
                counts, target, measured, out.p, out.i, out.d, out.ff, pwm, out.saturated
            )
        else:
            self.relay_output = relay_feedback(
                c.target - measured, self.relay_output, c.amplitude, c.hysteresis, self.bias
            )
            relay = (self.relay_output > self.bias) - (self.relay_output < self.bias)
            # integer PWM that stays inside bias +- amplitude
            if relay > 0:
                pwm = math.floor(self.bias + c.amplitude)
            elif relay < 0:
                pwm = math.ceil(self.bias - c.amplitude)
            else:
                pwm = round(self.bias)
            pwm = max(-pwm_max, min(pwm_max, pwm))
            wheel = WheelOutput(
                counts, float(c.target), measured, p=pwm - self.bias, ff=self.bias, pwm=pwm
            )
        status = TuneStatus(
            experiment=c.experiment,
            wheel=c.wheel,
            phase=phase,
            target=float(c.target),
            amplitude=float(c.amplitude),
            duration=float(c.duration),
            elapsed=elapsed,
            kp=None if c.kp is None else float(c.kp),
            bias=self.bias if c.experiment == "relay" else None,
            relay=relay,
        )
        return wheel, status


def start(params: ControllerParams, c: Tune, now: float) -> TuneRun:
    """Begin the experiment of a Tune that :func:`tune_problem` accepted, at ``now``."""
    wheel_pid = params.wheel_pid(side_of(c))
    bias = 0.0
    if c.experiment == "relay":
        bias = feedforward(wheel_pid, c.target) if c.bias is None else float(c.bias)
    own, settle_params = pid_params(c, wheel_pid)
    pid = None if own is None else Pid(own)
    settle = None if settle_params is None else Pid(settle_params)
    return TuneRun(c, now, bias, wheel_pid, pid, bias, settle, now)
