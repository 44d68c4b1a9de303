"""One control tick, pure and deterministic: telemetry + commands in -> motor PWM + state out.

The daemon, the simulator tests and log replay all call :meth:`Controller.tick`; it reads no
clock (``TickInput.now`` is the host's monotonic time of the tick) and draws on nothing but
its inputs and its own state, so feeding a run's logged inputs to a fresh ``Controller`` with
the same parameters gives the logged outputs bit for bit.

One tick, in order (the course's "second approach" plus arbitration and safety):

1. apply a parameter change (bumpless: PID integrals kept, odometry pose kept);
2. apply the commands received since the last tick, in arrival order; non-finite values are
   rejected with an event and change nothing;
3. odometry from the newest telemetry sample (cumulative counts, MCU microseconds): pose and
   the real wheel speeds w_L, w_R ("Calculate Pose 2");
4. mode, highest first: ``stop`` (held until a new cmd_vel, goal or tune), ``link_down`` (link
   down or telemetry stale: PWM 0, goal and tuning dropped, PIDs reset), ``tuning`` (a
   :class:`Tune` experiment on one wheel, until its duration), ``goal``, ``velocity`` (until
   the cmd_vel deadman ``cmd_timeout``), ``idle``;
5. the desired (v, w) of that mode, limited (ROS-2 ``SpeedLimiter`` rules);
6. inverse kinematics to the desired wheel speeds w_L^d, w_R^d (``wheel_speeds``);
7. one PID per wheel -> PWM, an int in [-pwm_max, pwm_max]; PWM exactly 0 for a wheel whose
   target is 0 and which stands still (no integrator creep at rest).

Tuning (only when asked, by a :class:`Tune` command) drives ONE wheel by the experiment's law
(a speed step under the wheel's PID, a relay around a target speed, or P-only control) while
the other wheel is held at 0 rad/s: the robot pivots about the held wheel, it does not drive
away. The experiment's PWM never leaves its amplitude limit; it ends at its duration
(``tune_done``) and is aborted by stop, link down, a cmd_vel, a goal or another tune
(``tune_aborted``).

The ``spin`` experiment is the wiring check's: ONE wheel at a fixed PWM (``amplitude``, at most
half of pwm_max, in the sign of ``target``), open loop, the other at PWM 0, so that a motor or
encoder wired backwards cannot make a speed loop run away. It is refused while a goal or a
non-zero cmd_vel runs, and aborted as soon as either wheel turns faster than ``|target|``;
however it ends, PWM 0 is then held as after a stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from robotd.core import goto
from robotd.core.kinematics import wheel_speeds
from robotd.core.limits import BodyLimiterState
from robotd.core.odometry import Odometry, OdometryState, Pose
from robotd.core.params import ControllerParams
from robotd.core.pid import Pid, PidOutput, PidParams, PidState
from robotd.core.tick_io import (
    ULTIMATE_SETTLE,
    ULTIMATE_START,
    CmdVel,
    Command,
    Event,
    Goal,
    GoalStatus,
    Mode,
    Stop,
    Telemetry,
    TickInput,
    TickOutput,
    Tune,
    TuneStatus,
    WheelOutput,
    all_finite,
)
from robotd.core.tuning import relay_feedback

__all__ = [
    "CmdVel",
    "Command",
    "Controller",
    "ControllerParams",
    "ControllerState",
    "Event",
    "Goal",
    "GoalStatus",
    "Mode",
    "Stop",
    "Telemetry",
    "TickInput",
    "TickOutput",
    "Tune",
    "TuneState",
    "TuneStatus",
    "WheelOutput",
]

Side = Literal["left", "right"]
TUNE_EXPERIMENTS = ("step", "relay", "ultimate", "spin")
SPIN_MAX_PWM_FRACTION = 0.5
"""spin is open loop: its PWM stays at or below this fraction of pwm_max."""
WHEELS: tuple[Side, Side] = ("left", "right")


# --- state ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TuneState:
    """What the controller remembers of a running experiment."""

    command: Tune
    start: float
    """TickInput.now of its first tick."""
    bias: float
    pid: PidState | None
    """step / ultimate: the experiment's own PID state."""
    relay_output: float
    settle: PidState | None = None
    """ultimate: the settle phase's PID state."""


@dataclass(frozen=True, slots=True)
class ControllerState:
    """A snapshot of everything the controller remembers (for logging and inspection)."""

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


@dataclass(slots=True)
class _TuneRun:
    command: Tune
    start: float
    bias: float
    pid: Pid | None
    relay_output: float
    settle: Pid | None = None

    def snapshot(self) -> TuneState:
        pid = None if self.pid is None else self.pid.state
        settle = None if self.settle is None else self.settle.state
        return TuneState(self.command, self.start, self.bias, pid, self.relay_output, settle)


@dataclass(slots=True)
class _Wheels:
    left: Pid
    right: Pid


@dataclass(slots=True)
class _Mutable:
    mode: Mode = "idle"
    velocity: CmdVel | None = None
    goal: Goal | None = None
    goal_direction: int | None = None
    goal_turning: bool = False
    stopped: bool = False
    last_now: float | None = None
    last_telemetry_now: float | None = None
    link_ok: bool = False
    limiter: BodyLimiterState = field(default_factory=BodyLimiterState)
    measured: tuple[float, float] = (0.0, 0.0)
    counts: tuple[int, int] = (0, 0)
    tune: _TuneRun | None = None


class Controller:
    """The control loop's state and its one operation, :meth:`tick`."""

    def __init__(self, params: ControllerParams | None = None) -> None:
        self._params = params if params is not None else ControllerParams()
        self._pids = _Wheels(
            Pid(self._params.wheel_pid("left")), Pid(self._params.wheel_pid("right"))
        )
        self._odometry = self._new_odometry(Pose())
        self._s = _Mutable()

    @property
    def params(self) -> ControllerParams:
        return self._params

    @property
    def state(self) -> ControllerState:
        s = self._s
        return ControllerState(
            mode=s.mode,
            odometry=self._odometry.snapshot(),
            pid_left=self._pids.left.state,
            pid_right=self._pids.right.state,
            limiter=s.limiter,
            velocity=s.velocity,
            goal=s.goal,
            goal_direction=s.goal_direction,
            stopped=s.stopped,
            last_now=s.last_now,
            last_telemetry_now=s.last_telemetry_now,
            link_ok=s.link_ok,
            measured=s.measured,
            counts=s.counts,
            tune=None if s.tune is None else s.tune.snapshot(),
        )

    def _new_odometry(self, pose: Pose) -> Odometry:
        g = self._params.geometry
        return Odometry(
            g.radius,
            g.track,
            # a wheel radius * f travels as far per count as radius with C / f counts
            g.counts_per_rev_left / g.radius_factor_left,
            g.counts_per_rev_right / g.radius_factor_right,
            g.odometry_method,
            pose,
        )

    # -- the steps of a tick ----------------------------------------------------------------

    def _apply_params(self, params: ControllerParams, events: list[Event]) -> None:
        old = self._params
        self._params = params
        self._pids.left.set_params(params.wheel_pid("left"))
        self._pids.right.set_params(params.wheel_pid("right"))
        if params.geometry != old.geometry:
            # Counter references may mean something else now; keep the pose, re-anchor counts.
            self._odometry = self._new_odometry(self._odometry.pose)
        events.append(Event("config_applied"))

    def _abort_goal(self, reason: str, events: list[Event]) -> None:
        if self._s.goal is not None:
            events.append(Event("goal_aborted", reason))
        self._s.goal = None
        self._s.goal_direction = None
        self._s.goal_turning = False

    def _end_tune(self, kind: str, reason: str, events: list[Event]) -> None:
        """End the running experiment (if any) with a ``tune_done``/``tune_aborted`` event."""
        run = self._s.tune
        if run is None:
            return
        c = run.command
        events.append(Event(kind, f"{c.experiment} {c.wheel}: {reason}"))
        self._s.tune = None
        if c.experiment == "spin":
            # The wiring may be wrong: no speed loop may brake the coasting wheel (it could
            # run away); PWM 0 is held as after a stop, until the next command.
            self._s.stopped = True
        # the wheel PIDs start again from rest, as after a stop
        self._pids.left.reset()
        self._pids.right.reset()

    def _apply_command(self, c: Command, now: float, events: list[Event]) -> None:
        s = self._s
        if isinstance(c, CmdVel):
            if not all_finite(c.linear, c.angular, c.t):
                events.append(Event("rejected", f"cmd_vel with a non-finite value: {c!r}"))
                return
            self._abort_goal("preempted by cmd_vel", events)
            self._end_tune("tune_aborted", "preempted by cmd_vel", events)
            s.stopped = False
            s.velocity = c
        elif isinstance(c, Goal):
            if not all_finite(c.x, c.y, c.t) or (c.theta is not None and not all_finite(c.theta)):
                events.append(Event("rejected", f"goal with a non-finite value: {c!r}"))
                return
            self._abort_goal("preempted by a new goal", events)
            self._end_tune("tune_aborted", "preempted by a goal", events)
            s.stopped = False
            s.velocity = None
            s.goal = c
            s.goal_direction = None
            s.goal_turning = False
            events.append(Event("goal_accepted", f"x={c.x!r} y={c.y!r} theta={c.theta!r}"))
        elif isinstance(c, Stop):
            if not all_finite(c.t):
                events.append(Event("rejected", f"stop with a non-finite time: {c!r}"))
                return
            self._abort_goal("stopped", events)
            self._end_tune("tune_aborted", "stopped", events)
            s.velocity = None
            if not s.stopped:
                events.append(Event("stop"))
            s.stopped = True
        elif isinstance(c, Tune):
            problem = self._tune_problem(c) or self._spin_busy(c)
            if problem is not None:
                events.append(Event("rejected", f"tune: {problem}"))
                return
            self._abort_goal("preempted by tune", events)
            self._end_tune("tune_aborted", "preempted by a new tune", events)
            s.stopped = False
            s.velocity = None
            s.tune = self._start_tune(c, now)
            events.append(
                Event(
                    "tune_started",
                    # float(): the same text whether the numbers came as ints or via JSON
                    f"{c.experiment} {c.wheel} target={float(c.target)!r} "
                    f"amplitude={float(c.amplitude)!r} duration={float(c.duration)!r} "
                    f"kp={None if c.kp is None else float(c.kp)!r} bias={s.tune.bias!r}",
                )
            )
        else:
            events.append(Event("rejected", f"unknown command {c!r}"))

    # -- tuning ------------------------------------------------------------------------------

    def _feedforward(self, side: Side, target: float) -> float:
        pid = self._params.pid_left if side == "left" else self._params.pid_right
        return pid.ff_static * ((target > 0) - (target < 0)) + pid.ff_velocity * target

    def _tune_problem(self, c: Tune) -> str | None:
        """Why this Tune cannot run (None when it can); never raises on odd field types."""
        p = self._params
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
        if c.experiment == "relay":
            side: Side = "left" if c.wheel == "left" else "right"
            bias = self._feedforward(side, c.target) if c.bias is None else c.bias
            if abs(bias) + c.amplitude > p.pwm_max:
                return f"bias {bias!r} +- amplitude {c.amplitude!r} is beyond pwm_max {p.pwm_max}"
        return None

    def _spin_busy(self, c: Tune) -> str | None:
        """A wiring check never preempts driving: refused while a goal or a motion runs."""
        s = self._s
        if c.experiment != "spin":
            return None
        if s.goal is not None:
            return "spin refused while a goal is active"
        v = s.velocity
        if v is not None and (v.linear != 0.0 or v.angular != 0.0):
            return "spin refused while a velocity command (teleop) is active"
        return None

    def _spin_overspeed(self, run: _TuneRun) -> str | None:
        """spin: why it must stop now, if a wheel turns faster than its bound ``|target|``.
        Either wheel: with wrong wiring the one that turns may not be the one driven."""
        bound = abs(run.command.target)
        for side, speed in zip(WHEELS, self._s.measured, strict=True):
            if abs(speed) > bound:
                return f"{side} wheel at {speed:.2f} rad/s, beyond the bound {bound!r} rad/s"
        return None

    def _start_tune(self, c: Tune, now: float) -> _TuneRun:
        side: Side = "left" if c.wheel == "left" else "right"
        limit = float(c.amplitude)
        pid: Pid | None = None
        settle: Pid | None = None
        bias = 0.0
        own = self._params.wheel_pid(side).model_copy(
            update={"output_min": -limit, "output_max": limit}
        )
        if c.experiment == "step":
            pid = Pid(own)
        elif c.experiment == "ultimate":
            # the course's experiment settles on the bare PI: no reference model lagging the
            # start of the P-only trial
            settle = Pid(own.model_copy(update={"reference_tau": 0.0}))
            wheel = self._params.wheel_pid(side)
            assert c.kp is not None
            pid = Pid(
                PidParams(
                    kp=c.kp,
                    ff_static=wheel.ff_static,
                    ff_velocity=wheel.ff_velocity,
                    output_min=-limit,
                    output_max=limit,
                )
            )
        else:
            bias = self._feedforward(side, c.target) if c.bias is None else float(c.bias)
        self._pids.left.reset()
        self._pids.right.reset()
        return _TuneRun(c, now, bias, pid, bias, settle)

    def _tune_wheel(
        self, run: _TuneRun, measured: float, dt: float
    ) -> tuple[WheelOutput, TuneStatus, int]:
        """The experiment's PWM for its wheel this tick (within its amplitude limit)."""
        c, limit = run.command, self._params.pwm_max
        elapsed = self._s.last_now - run.start if self._s.last_now is not None else 0.0
        relay = 0
        phase = c.experiment
        if c.experiment == "spin":
            # open loop, in the direction of target; no PID that a wrong wiring could run away
            pwm = (1 if c.target > 0 else -1) * min(limit, math.floor(c.amplitude))
            wheel = WheelOutput(0, 0.0, measured, ff=float(pwm), pwm=pwm)
        elif run.pid is not None:
            pid, target = run.pid, float(c.target)
            if run.settle is not None:
                phase = "trial"
                if elapsed < ULTIMATE_SETTLE * c.duration:
                    phase, pid, target = "settle", run.settle, ULTIMATE_START * c.target
            out = pid.step(target, measured, dt)
            cap = min(limit, math.floor(c.amplitude))
            pwm = 0 if not math.isfinite(out.output) else max(-cap, min(cap, round(out.output)))
            wheel = WheelOutput(
                0, target, measured, out.p, out.i, out.d, out.ff, pwm, out.saturated
            )
        else:
            run.relay_output = relay_feedback(
                c.target - measured, run.relay_output, c.amplitude, c.hysteresis, run.bias
            )
            relay = (run.relay_output > run.bias) - (run.relay_output < run.bias)
            # integer PWM that stays inside bias +- amplitude
            if relay > 0:
                pwm = math.floor(run.bias + c.amplitude)
            elif relay < 0:
                pwm = math.ceil(run.bias - c.amplitude)
            else:
                pwm = round(run.bias)
            pwm = max(-limit, min(limit, pwm))
            wheel = WheelOutput(
                0, float(c.target), measured, p=pwm - run.bias, ff=run.bias, pwm=pwm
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
            bias=run.bias if c.experiment == "relay" else None,
            relay=relay,
        )
        return wheel, status, pwm

    def _odometry_update(self, inp: TickInput) -> None:
        s, g = self._s, self._params.geometry
        tel = inp.telemetry
        if not inp.link_up or tel is None:
            return
        left, right = g.wheel_counts(tel.left, tel.right)
        upd = self._odometry.update(left, right, tel.mcu_us)
        s.counts = (left, right)
        s.measured = (upd.w_left, upd.w_right)
        s.last_telemetry_now = inp.now

    def _link_state(self, inp: TickInput, events: list[Event]) -> bool:
        s = self._s
        fresh = (
            s.last_telemetry_now is not None
            and inp.now - s.last_telemetry_now <= self._params.telemetry_timeout
        )
        ok = inp.link_up and fresh
        if ok != s.link_ok:
            if ok:
                events.append(Event("link_up"))
            else:
                reason = "link down" if not inp.link_up else "telemetry timeout"
                events.append(Event("link_down", reason))
                # The MCU may restart its counters: keep the pose, forget the references.
                self._odometry.reset(self._odometry.pose)
                s.measured = (0.0, 0.0)
        s.link_ok = ok
        return ok

    def _goal_command(self, events: list[Event]) -> tuple[float, float, GoalStatus | None]:
        s, p = self._s, self._params
        goal = s.goal
        assert goal is not None
        pose = self._odometry.pose
        if p.goal.method == "course":
            r = goto.go_to_pose_course(pose, goal.x, goal.y, p.course_goto())
            v, w, reached, distance = r.v, r.w, r.reached, r.distance
            heading_error = None
        else:
            res = goto.go_to_pose(
                pose, goto.Goal(goal.x, goal.y, goal.theta), p.goal.polar, s.goal_direction,
                s.goal_turning,
            )
            s.goal_direction, s.goal_turning = res.direction, res.turning
            v, w, reached, distance = res.v, res.w, res.reached, res.distance
            heading_error = res.heading_error
        status = GoalStatus(goal.x, goal.y, goal.theta, distance, heading_error)
        if reached:
            events.append(Event("goal_reached", f"x={goal.x!r} y={goal.y!r} theta={goal.theta!r}"))
            s.goal = None
            s.goal_direction = None
            s.goal_turning = False
            return 0.0, 0.0, status
        return v, w, status

    def _wheel(self, pid: Pid, target: float, measured: float, dt: float) -> PidOutput | None:
        """PID step, or None for 'PWM exactly 0' (target 0 and wheel at rest)."""
        if target == 0.0 and abs(measured) <= self._params.standstill_speed:
            pid.reset()
            return None
        return pid.step(target, measured, dt)

    def tick(self, inp: TickInput) -> TickOutput:
        """One control period: see the module docstring for the order of the steps."""
        s = self._s
        events: list[Event] = []
        if inp.params is not None:
            self._apply_params(inp.params, events)
        p = self._params

        # dt of this tick from the host's monotonic times: bounded so a stalled loop does not
        # dump one huge step into the integrators, and never <= 0 (first tick: the period).
        if s.last_now is None or inp.now <= s.last_now:
            dt = p.period
        else:
            dt = min(inp.now - s.last_now, 5.0 * p.period)
        s.last_now = inp.now

        for c in inp.commands:
            self._apply_command(c, inp.now, events)
        self._odometry_update(inp)
        link_ok = self._link_state(inp, events)
        if not link_ok:
            self._abort_goal("link down", events)
            self._end_tune("tune_aborted", "link down", events)
        run = s.tune
        if run is not None and run.command.experiment == "spin":
            overspeed = self._spin_overspeed(run)
            if overspeed is not None:
                self._end_tune("tune_aborted", overspeed, events)
                run = None
        if run is not None and inp.now - run.start >= run.command.duration:
            self._end_tune(
                "tune_done", f"duration {float(run.command.duration)!r} s reached", events
            )

        # deadman: a velocity command only lives cmd_timeout after it was received
        if s.velocity is not None and inp.now - s.velocity.t > p.cmd_timeout:
            # a zero command expiring (a released teleop) is no news
            if s.velocity.linear != 0.0 or s.velocity.angular != 0.0:
                events.append(Event("cmd_timeout", f"no cmd_vel for {p.cmd_timeout!r} s"))
            s.velocity = None

        goal_status: GoalStatus | None = None
        cmd_v = cmd_w = 0.0
        mode: Mode
        if s.stopped:
            mode = "stop"
        elif not link_ok:
            mode = "link_down"
        elif s.tune is not None:
            mode = "tuning"
        elif s.goal is not None:
            mode = "goal"
            cmd_v, cmd_w, goal_status = self._goal_command(events)
        elif s.velocity is not None:
            mode = "velocity"
            cmd_v, cmd_w = s.velocity.linear, s.velocity.angular
        else:
            mode = "idle"
        s.mode = mode

        measured_l, measured_r = s.measured
        out_l = out_r = None
        tune_status: TuneStatus | None = None
        tuned: tuple[WheelOutput, int] | None = None
        if mode == "tuning":
            assert s.tune is not None
            lim_v = lim_w = 0.0
            s.limiter = BodyLimiterState()
            # spin leaves the other wheel at PWM 0; the others hold it at 0 rad/s
            hold = s.tune.command.experiment != "spin"
            if s.tune.command.wheel == "left":
                target_l, target_r = s.tune.command.target, 0.0
                wheel_out, tune_status, pwm = self._tune_wheel(s.tune, measured_l, dt)
                if hold:
                    out_r = self._wheel(self._pids.right, 0.0, measured_r, dt)
            else:
                target_l, target_r = 0.0, s.tune.command.target
                wheel_out, tune_status, pwm = self._tune_wheel(s.tune, measured_r, dt)
                if hold:
                    out_l = self._wheel(self._pids.left, 0.0, measured_l, dt)
            tuned = (wheel_out, pwm)
        elif mode in ("stop", "link_down"):
            # Immediate zero, not ramped; the next start ramps up from rest.
            lim_v = lim_w = 0.0
            s.limiter = BodyLimiterState()
            target_l = target_r = 0.0
            self._pids.left.reset()
            self._pids.right.reset()
        else:
            s.limiter, (lim_v, lim_w) = p.limits.step(s.limiter, cmd_v, cmd_w, dt)
            g = p.geometry
            target_l, target_r = wheel_speeds(lim_v, lim_w, g.radius, g.track)
            if p.max_wheel_speed is not None:
                peak = max(abs(target_l), abs(target_r))
                if peak > p.max_wheel_speed:
                    scale = p.max_wheel_speed / peak  # both together: keep the curvature
                    target_l, target_r = target_l * scale, target_r * scale
            out_l = self._wheel(self._pids.left, target_l, measured_l, dt)
            out_r = self._wheel(self._pids.right, target_r, measured_r, dt)

        pwm_l, pwm_r = self._pwm(out_l), self._pwm(out_r)
        wheel_l = self._wheel_output(s.counts[0], target_l, measured_l, out_l, pwm_l)
        wheel_r = self._wheel_output(s.counts[1], target_r, measured_r, out_r, pwm_r)
        if tuned is not None:
            assert tune_status is not None
            if tune_status.wheel == "left":
                pwm_l, wheel_l = tuned[1], replace(tuned[0], counts=s.counts[0])
            else:
                pwm_r, wheel_r = tuned[1], replace(tuned[0], counts=s.counts[1])
        channel_0, channel_1 = p.geometry.channel_pwm(pwm_l, pwm_r)
        pose = self._odometry.pose
        odo = self._odometry.state
        return TickOutput(
            now=inp.now,
            pwm_left=channel_0,
            pwm_right=channel_1,
            mode=mode,
            x=pose.x,
            y=pose.y,
            theta=pose.theta,
            v=odo.v if link_ok else 0.0,
            w=odo.w if link_ok else 0.0,
            cmd_v=cmd_v,
            cmd_w=cmd_w,
            limited_v=lim_v,
            limited_w=lim_w,
            left=wheel_l,
            right=wheel_r,
            events=tuple(events),
            goal=goal_status,
            dt=dt,
            tune=tune_status,
        )

    def _pwm(self, out: PidOutput | None) -> int:
        if out is None or not math.isfinite(out.output):
            return 0
        limit = self._params.pwm_max
        return max(-limit, min(limit, round(out.output)))

    @staticmethod
    def _wheel_output(
        counts: int, target: float, measured: float, out: PidOutput | None, pwm: int
    ) -> WheelOutput:
        if out is None:
            return WheelOutput(counts, target, measured, pwm=pwm)
        return WheelOutput(
            counts, target, measured, out.p, out.i, out.d, out.ff, pwm, out.saturated
        )
