"""One control tick, pure and deterministic: telemetry + commands in -> motor PWM + state out.

The daemon, the simulator tests and log replay all call :meth:`Controller.tick`; it reads no
clock (``TickInput.now`` is the host's monotonic time of the tick) and draws on nothing but
its inputs and its own state, so feeding a run's logged inputs to a fresh ``Controller`` with
the same parameters gives the logged outputs bit for bit; :meth:`Controller.export_state` and
:meth:`Controller.restore` let a replay start at any tick instead of the first.

One tick, in order (the course's "second approach" plus arbitration and safety):

1. apply a parameter change (bumpless: PID integrals kept, odometry pose kept);
2. apply the commands received since the last tick, in arrival order; non-finite values are
   rejected with an event and change nothing;
3. odometry over every telemetry sample of the tick (cumulative counts, MCU microseconds): the
   pose by ``geometry.odometry_method`` (exact arcs by default), the real (v, w) and wheel
   speeds w_L, w_R as Calculate Pose 2's step 2, over the whole tick; link state; expiries
   (a tuning run's duration and its deadman ``tune_deadman``, the cmd_vel deadman
   ``cmd_timeout``); a device reboot (``TickInput.epoch`` changed) re-baselines the odometry
   with the pose kept and aborts the goal;
4. mode, highest first: ``stop`` (held until a new cmd_vel, goal or tune), ``link_down`` (link
   down or telemetry stale: PWM 0, goal and tuning dropped, PIDs reset), ``tuning`` (a
   :mod:`~robotd.core.experiments` run on one wheel, the other held at 0 rad/s), ``goal``,
   ``velocity``, ``idle``; and the desired (v, w) of that mode. While the firmware does not
   apply the host's commands (``TickInput.firmware_applying`` False) the wheels are held as
   in ``stop`` (PWM 0, PIDs reset: no wind-up against an undriven motor) and the limiter
   follows the MEASURED body velocity, so that when commands get through again the robot
   resumes from what it really does, under the acceleration limits; a tuning run is aborted;
5. that (v, w) limited (ROS-2 ``SpeedLimiter`` rules), inverse kinematics to the wheel
   targets w_L^d, w_R^d (:mod:`robotd.core.drive`);
6. one PID per wheel -> PWM, an int in [-pwm_max, pwm_max]; PWM exactly 0 for a wheel whose
   target is 0 and which stands still (no integrator creep at rest), and for both wheels in
   ``idle`` or ``velocity`` once the limited command is 0 (no speed loop holding 0 rad/s: wired
   backwards, it ran away). In ``tuning`` the
   experiment gives its wheel's PWM. A PID step that would overflow gives that wheel PWM 0,
   resets its PID and a ``fault`` event, never an exception out of the tick.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

from robotd.core import controller_state, goto
from robotd.core.controller_inputs import InputSteps
from robotd.core.controller_state import ControllerState
from robotd.core.drive import AT_REST, WheelTargets, body_to_wheels, wheel_pwm
from robotd.core.experiments import DEADMAN_ABORT, TuneRun, TuneState
from robotd.core.limits import BodyLimiterState
from robotd.core.odometry import Odometry, Pose
from robotd.core.params import ControllerParams
from robotd.core.pid import Pid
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
    TuneAlive,
    TuneStatus,
    WheelOutput,
    all_finite,
)

__all__ = [
    "ULTIMATE_SETTLE",
    "ULTIMATE_START",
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
    "TuneAlive",
    "TuneState",
    "TuneStatus",
    "WheelOutput",
]


# --- state ----------------------------------------------------------------------------------


@dataclass(slots=True)
class _Wheels:
    left: Pid
    right: Pid

    def reset(self) -> None:
        self.left.reset()
        self.right.reset()


@dataclass(slots=True)
class _Mutable:
    """The tick's memory besides the PIDs and the odometry; each field is the
    ControllerState field of the same name (the tuning run as its TuneState there)."""

    mode: Mode = "idle"
    velocity: CmdVel | None = None
    goal: Goal | None = None
    goal_direction: int | None = None
    goal_turning: bool = False
    goal_progress: goto.GoalProgress | None = None
    stopped: bool = False
    last_now: float | None = None
    last_telemetry_now: float | None = None
    link_ok: bool = False
    limiter: BodyLimiterState = field(default_factory=BodyLimiterState)
    measured: tuple[float, float] = (0.0, 0.0)
    counts: tuple[int, int] = (0, 0)
    tune: TuneRun | None = None
    epoch: int = 0


_PLAIN = tuple(f.name for f in fields(_Mutable) if f.name != "tune")


class _Demand(NamedTuple):
    """What the mode that rules this tick asks of the body, before limits."""

    mode: Mode
    v: float = 0.0
    w: float = 0.0
    goal: GoalStatus | None = None


_HOLD: frozenset[Mode] = frozenset({"stop", "link_down"})
_AT_REST_MODES: frozenset[Mode] = frozenset({"idle", "velocity"})
"""Modes whose wheels are held at PWM 0 once their targets are 0 (a cmd_vel of 0, its end)."""


class Controller(InputSteps):
    """The control loop's state and its one operation, :meth:`tick`."""

    def __init__(self, params: ControllerParams | None = None) -> None:
        self._params = params if params is not None else ControllerParams()
        self._glitch_bound = self._params.glitch_wheel_speed()  # once per parameter set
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
            odometry=self._odometry.snapshot(),
            pid_left=self._pids.left.state,
            pid_right=self._pids.right.state,
            tune=None if s.tune is None else s.tune.snapshot(),
            **{name: getattr(s, name) for name in _PLAIN},
        )

    def export_state(self) -> dict[str, Any]:
        """Everything the controller remembers as plain JSON values, floats exact (a versioned
        dict, :mod:`robotd.core.controller_state`): :meth:`restore` continues from it."""
        return controller_state.to_dict(self.state)

    @classmethod
    def restore(cls, params: ControllerParams, state: Mapping[str, Any]) -> Controller:
        """A controller that goes on exactly as the one whose :meth:`export_state` gave
        ``state``, with ``params`` its parameters then. ValueError naming the field for a
        state of another schema version, with a missing or extra key, or a wrong value."""
        snap = controller_state.from_dict(state)
        ctl = cls(params)
        ctl._pids = _Wheels(
            Pid(params.wheel_pid("left"), snap.pid_left),
            Pid(params.wheel_pid("right"), snap.pid_right),
        )
        ctl._odometry.restore(snap.odometry)
        ctl._s = _Mutable(
            tune=None if snap.tune is None else TuneRun.from_state(snap.tune),
            **{name: getattr(snap, name) for name in _PLAIN},
        )
        return ctl

    def _new_odometry(self, pose: Pose) -> Odometry:
        g = self._params.geometry
        return Odometry(g.radius, g.track, *g.odometry_counts_per_rev(), g.odometry_method, pose)

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, inp: TickInput) -> TickOutput:
        """One control period: see the module docstring for the order of the steps."""
        events: list[Event] = []
        dt, speeds_known = self._take_inputs(inp, events)
        demand = self._select_mode(inp.now, events)
        # Re-anchored odometry (a reboot, a wiring change, a new connection) has no wheel speed
        # until two samples: a PID would drive against a placeholder 0 rad/s. Held until then;
        # the tick that measures one resumes from it (limiter seeded, PIDs from rest).
        measured = self._odometry.state.measured
        if measured and not speeds_known:
            self._resume_from_measured()
        hold = demand.mode in _HOLD or not inp.firmware_applying or not measured
        targets = self._wheel_targets(demand, dt, hold)
        # At rest, the limiter's ramp ended at 0: PWM 0, no speed loop holding 0 rad/s (as
        # ros_arduino_bridge stops its PID when not moving). That loop turned a motor or an
        # encoder wired backwards into a runaway at full PWM that ran on in idle for ever.
        hold = hold or (demand.mode in _AT_REST_MODES and targets == AT_REST)
        left, right, tune = self._drive_wheels(demand.mode, targets, inp.now, dt, hold, events)
        channel_0, channel_1 = self._params.geometry.channel_pwm(left.pwm, right.pwm)
        pose = self._odometry.pose
        odo = self._odometry.state
        link_ok = self._s.link_ok
        return TickOutput(
            now=inp.now,
            pwm_left=channel_0,
            pwm_right=channel_1,
            mode=demand.mode,
            x=pose.x,
            y=pose.y,
            theta=pose.theta,
            v=odo.v if link_ok else 0.0,
            w=odo.w if link_ok else 0.0,
            cmd_v=demand.v,
            cmd_w=demand.w,
            limited_v=targets.v,
            limited_w=targets.w,
            left=left,
            right=right,
            events=tuple(events),
            goal=demand.goal,
            dt=dt,
            tune=tune,
        )

    # -- 1.-3. parameters, commands, odometry, link, expiries ------------------------------------

    def _take_inputs(self, inp: TickInput, events: list[Event]) -> tuple[float, bool]:
        """Everything the tick learns before choosing a mode; returns the tick's dt and
        whether the wheel speeds were measured before this tick's samples."""
        s = self._s
        if inp.params is not None:
            self._apply_params(inp.params, events)
        p = self._params

        # dt of this tick from the host's monotonic times: bounded so a stalled loop does not
        # dump one huge step into the integrators, and never <= 0 (first tick: the period).
        # Nor below half a period: the deadline after a late tick can come 1 ms after it,
        # and a derivative over 1 ms turns one encoder count into a PWM kick.
        if s.last_now is None or inp.now <= s.last_now:
            dt = p.period
        else:
            dt = min(max(inp.now - s.last_now, 0.5 * p.period), 5.0 * p.period)
        s.last_now = inp.now

        for i, c in enumerate(inp.commands):
            first = len(events)
            self._apply_command(c, inp.now, events)
            events[first:] = [e._replace(command=i) for e in events[first:]]
        if inp.epoch != s.epoch:
            self._device_rebooted(inp.epoch, events)
        speeds_known = self._odometry_update(inp, events)
        if not self._link_state(inp, events):
            self._abort_goal("link down", events)
            self._end_tune("tune_aborted", "link down", events)
        if not inp.firmware_applying:
            self._end_tune("tune_aborted", "firmware not applying the host's commands", events)
        run = s.tune
        if run is not None:
            overspeed = run.overspeed(s.measured)
            if overspeed is not None:
                self._end_tune("tune_aborted", overspeed, events, hold=True)
                run = None
        if run is not None and run.over(inp.now):
            self._end_tune(
                "tune_done", f"duration {float(run.command.duration)!r} s reached", events,
                hold=True,
            )
        elif run is not None and inp.now - run.alive > p.tune_deadman:
            # its client went away without a word (killed, or its network gone): an
            # experiment drives the robot, so it ends as a cmd_vel stream that stops coming
            self._end_tune(
                "tune_aborted", f"{DEADMAN_ABORT} for {p.tune_deadman!r} s",
                events, hold=True,
            )

        # deadman: a velocity command only lives cmd_timeout after it was received
        if s.velocity is not None and inp.now - s.velocity.t > p.cmd_timeout:
            # a zero command expiring (a released teleop) is no news
            if s.velocity.linear != 0.0 or s.velocity.angular != 0.0:
                events.append(Event("cmd_timeout", f"no cmd_vel for {p.cmd_timeout!r} s"))
            s.velocity = None
        if not inp.firmware_applying and s.goal_progress is not None:
            # a goal waits (held), its progress check paused: the held time does not count
            s.goal_progress = s.goal_progress._replace(since=s.goal_progress.since + dt)
        return dt, speeds_known

    def _apply_params(self, params: ControllerParams, events: list[Event]) -> None:
        old = self._params
        self._params = params
        self._glitch_bound = params.glitch_wheel_speed()
        self._pids.left.set_params(params.wheel_pid("left"))
        self._pids.right.set_params(params.wheel_pid("right"))
        if params.geometry != old.geometry:
            state = self._odometry.state
            self._odometry = self._new_odometry(state.pose)
            if params.geometry.wiring() == old.geometry.wiring():
                # Counts are still counts: a new radius, track or C only says what they are
                # worth, so the references stay and the speeds go on being measured.
                self._odometry.restore(state)
            else:
                # The counts and PWMs are other channels' or signs now: re-anchored (the
                # speeds unknown until measured again), and no experiment runs across it.
                self._end_tune("tune_aborted", "the wiring changed", events)
        events.append(Event("config_applied"))

    # -- 4. which command rules ------------------------------------------------------------------

    def _select_mode(self, now: float, events: list[Event]) -> _Demand:
        """The mode, highest first, and the body velocity it asks for."""
        s = self._s
        if s.stopped:
            demand = _Demand("stop")
        elif not s.link_ok:
            demand = _Demand("link_down")
        elif s.tune is not None:
            demand = _Demand("tuning")
        elif s.goal is not None:
            demand = self._goal_demand(now, events)
        elif s.velocity is not None:
            demand = _Demand("velocity", s.velocity.linear, s.velocity.angular)
        else:
            demand = _Demand("idle")
        s.mode = demand.mode
        return demand

    def _goal_demand(self, now: float, events: list[Event]) -> _Demand:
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
        if not reached:  # and a goal only lives while it brings the robot closer
            g = p.goal
            s.goal_progress, stalled = goto.progress_step(
                s.goal_progress, distance, heading_error, now, g.progress_distance,
                g.progress_angle, g.progress_timeout)
            if stalled:
                angle = "" if heading_error is None else f" and {g.progress_angle!r} rad"
                self._abort_goal(f"no progress: came less than {g.progress_distance!r} m"
                                 f"{angle} closer in {g.progress_timeout!r} s", events)
                return _Demand("idle", 0.0, 0.0)
        if reached:
            events.append(Event("goal_reached", f"x={goal.x!r} y={goal.y!r} theta={goal.theta!r}"))
            self._drop_goal()
            return _Demand("goal", 0.0, 0.0, status)
        return _Demand("goal", v, w, status)

    # -- 5. limits and inverse kinematics --------------------------------------------------------

    def _resume_from_measured(self) -> None:
        self._s.limiter = self._limiter_at_measured()
        self._pids.reset()

    def _limiter_at_measured(self) -> BodyLimiterState:
        """The limiter as if it had commanded what the robot does (the odometry's v, w)."""
        odo = self._odometry.state
        v, w = (odo.v, odo.w) if all_finite(odo.v, odo.w) else (0.0, 0.0)
        return BodyLimiterState((v, w), (v, w))

    def _wheel_targets(self, demand: _Demand, dt: float, hold: bool) -> WheelTargets:
        s = self._s
        if hold and demand.mode not in _HOLD:
            # The firmware does not apply our commands: the limiter follows what the robot
            # really does, so a resume is limited from there (never a jump to the old command).
            s.limiter = self._limiter_at_measured()
            return AT_REST
        if demand.mode in _HOLD or demand.mode == "tuning":
            # Immediate zero, not ramped; the next start ramps up from rest.
            s.limiter = BodyLimiterState()
            if demand.mode in _HOLD:
                return AT_REST
            assert s.tune is not None
            c = s.tune.command
            if c.wheel == "left":
                return WheelTargets(0.0, 0.0, c.target, 0.0)
            return WheelTargets(0.0, 0.0, 0.0, c.target)
        s.limiter, targets = body_to_wheels(self._params, s.limiter, demand.v, demand.w, dt)
        return targets

    # -- 6. one PID (or the experiment) per wheel -> PWM -----------------------------------------

    def _drive_wheels(
        self,
        mode: Mode,
        targets: WheelTargets,
        now: float,
        dt: float,
        hold: bool,
        events: list[Event],
    ) -> tuple[WheelOutput, WheelOutput, TuneStatus | None]:
        s, p = self._s, self._params
        if hold:
            self._pids.reset()
            return (
                WheelOutput(s.counts[0], targets.left, s.measured[0]),
                WheelOutput(s.counts[1], targets.right, s.measured[1]),
                None,
            )
        # tuning: the experiment drives its wheel; the other one is held at 0 by its own PID
        # (spin: at PWM 0, no speed loop on a wheel whose wiring is not known yet)
        run = s.tune if mode == "tuning" else None
        status: TuneStatus | None = None
        wheels: list[WheelOutput] = []
        for k, (side, pid, target) in enumerate(
            (("left", self._pids.left, targets.left), ("right", self._pids.right, targets.right))
        ):
            if run is not None and run.command.wheel == side:
                wheel, status = run.step(now, s.counts[k], s.measured[k], dt, p.pwm_max)
            elif run is not None and run.command.experiment == "spin":
                pid.reset()
                wheel = WheelOutput(s.counts[k], 0.0, s.measured[k])
            else:
                try:
                    wheel = wheel_pwm(p, pid, s.counts[k], target, s.measured[k], dt)
                except ValueError as exc:
                    if not str(exc).startswith("PID overflow"):
                        raise
                    # Refused rather than remembered: this wheel stops, its PID starts afresh.
                    pid.reset()
                    wheel = WheelOutput(s.counts[k], target, s.measured[k])
                    events.append(Event("fault", f"{side} wheel: {exc}"))
            wheels.append(wheel)
        return wheels[0], wheels[1], status
