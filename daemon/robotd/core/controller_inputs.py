"""What :meth:`robotd.core.controller.Controller.tick` learns from its inputs (steps 2 and
3): a command applied (cmd_vel, goal, stop, tune, a tune's keep-alive; non-finite values
rejected with an event, and a goal heading under goal.method "course", which reaches the
position only), a goal aborted, a tuning run ended, a device reboot handled, the odometry
updated over every telemetry sample of the tick (the pose by exact arcs by default, the speeds
over the whole tick), the link state followed.

:class:`~robotd.core.controller.Controller` inherits these methods, which read and write its
state and nothing else; the order in which a tick calls them stays in the controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from robotd.core import experiments
from robotd.core.params import (
    GLITCH_MARGIN,
    MAX_ANGULAR,
    MAX_GOAL_COORDINATE,
    MAX_LINEAR,
    MAX_WHEEL_SPEED,
)
from robotd.core.tick_io import (
    CmdVel,
    Command,
    Event,
    Goal,
    Stop,
    TickInput,
    Tune,
    TuneAlive,
    all_finite,
)

if TYPE_CHECKING:
    from robotd.core.controller import _Mutable, _Wheels
    from robotd.core.odometry import Odometry
    from robotd.core.params import ControllerParams


class InputSteps:
    """The input handling of the controller (a base of ``Controller``)."""

    _params: ControllerParams
    _pids: _Wheels
    _odometry: Odometry
    _s: _Mutable

    def _device_rebooted(self, epoch: int, events: list[Event]) -> None:
        """The MCU restarted: its counts begin again at 0, which is not travel. Keep the pose,
        forget the count references (the next sample only initialises; the wheels are held
        until a speed is measured again, and resume from it); a goal is dropped, as the device
        lost its state and the operator should know."""
        s = self._s
        s.epoch = epoch
        self._odometry.reset(self._odometry.pose)
        s.measured = (0.0, 0.0)
        events.append(
            Event("odometry_rebaselined", f"device rebooted (epoch {epoch}): pose kept")
        )
        self._abort_goal(f"device rebooted (epoch {epoch})", events)
        self._end_tune("tune_aborted", f"device rebooted (epoch {epoch})", events)

    def _abort_goal(self, reason: str, events: list[Event]) -> None:
        if self._s.goal is not None:
            events.append(Event("goal_aborted", reason))
        self._drop_goal()

    def _drop_goal(self) -> None:
        """Forget the goal and what its law and progress check remembered of it."""
        self._s.goal = None
        self._s.goal_direction = None
        self._s.goal_turning = False
        self._s.goal_progress = None

    def _end_tune(self, kind: str, reason: str, events: list[Event], *,
                  hold: bool = False) -> None:
        """End the running experiment (if any) with a ``tune_done``/``tune_aborted`` event;
        `hold`: PWM 0 is held afterwards, as after a stop (below)."""
        run = self._s.tune
        if run is None:
            return
        c = run.command
        events.append(Event(kind, f"{c.experiment} {c.wheel}: {reason}"))
        self._s.tune = None
        self._pids.reset()  # the wheel PIDs start again from rest, as after a stop
        # At its end, or stopped for turning the wrong way (and a spin however it ended),
        # PWM 0 is held as after a stop, until the next command: the wiring may be wrong (the
        # check is not required), and a speed loop braking the coasting wheel to rest would
        # then drive it ever faster (a step on an encoder wired backwards had left the wheel
        # at full PWM in idle, for ever). Other ends bring their own: a stop, a new command,
        # a link down.
        if hold or c.experiment == "spin":
            self._s.stopped = True

    def _apply_command(self, c: Command, now: float, events: list[Event]) -> None:
        s = self._s
        if isinstance(c, CmdVel):
            if not all_finite(c.linear, c.angular, c.t):
                events.append(Event("rejected", f"cmd_vel with a non-finite value: {c!r}"))
                return
            if abs(c.linear) > MAX_LINEAR or abs(c.angular) > MAX_ANGULAR:
                # what the bus refuses too: a finite 1e307 made infinite wheel targets, and
                # the tick raised (with no velocity limit configured)
                events.append(Event("rejected", f"cmd_vel beyond {MAX_LINEAR:g} m/s or "
                                    f"{MAX_ANGULAR:g} rad/s: {c!r}"))
                return
            self._abort_goal("preempted by cmd_vel", events)
            self._end_tune("tune_aborted", "preempted by cmd_vel", events)
            s.stopped = False
            s.velocity = c
        elif isinstance(c, Goal):
            if not all_finite(c.x, c.y, c.t) or (c.theta is not None and not all_finite(c.theta)):
                events.append(Event("rejected", f"goal with a non-finite value: {c!r}"))
                return
            if max(abs(c.x), abs(c.y)) > MAX_GOAL_COORDINATE:
                # its distance overflowed to inf, and a state holding it could not be restored
                events.append(Event("rejected", f"goal beyond {MAX_GOAL_COORDINATE:g} m: {c!r}"))
                return
            if c.theta is not None and self._params.goal.method == "course":
                # the course's Go To Pose reaches the position only: accepted, the heading was
                # dropped and the goal still reported reached "with" it
                events.append(Event("rejected", f"goal with theta={c.theta!r} refused: "
                                    'goal.method "course" (the course\'s Go To Pose) reaches '
                                    "the position only; send the goal without theta, or use "
                                    'goal.method "polar"'))
                return
            self._abort_goal("preempted by a new goal", events)
            self._end_tune("tune_aborted", "preempted by a goal", events)
            s.stopped = False
            s.velocity = None
            s.goal = c
            s.goal_direction = None
            s.goal_turning = False
            s.goal_progress = None  # starts at the goal's first tick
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
            problem = experiments.tune_problem(self._params, c) or experiments.spin_busy(
                c, s.goal is not None, s.velocity)
            if problem is not None:
                events.append(Event("rejected", f"tune: {problem}"))
                return
            self._abort_goal("preempted by tune", events)
            self._end_tune("tune_aborted", "preempted by a new tune", events)
            s.stopped = False
            s.velocity = None
            s.tune = experiments.start(self._params, c, now)
            self._pids.reset()
            events.append(Event("tune_started", s.tune.describe()))
        elif isinstance(c, TuneAlive):
            if not all_finite(c.t):
                events.append(Event("rejected", f"tune/alive with a non-finite time: {c!r}"))
                return
            if s.tune is not None:  # after the end, a late one is no news
                s.tune.alive = now
        else:
            events.append(Event("rejected", f"unknown command {c!r}"))

    def _odometry_update(self, inp: TickInput, events: list[Event]) -> bool:
        """The pose and speeds from this tick's samples; whether the speeds were measured
        before them (False: the odometry was re-anchored and has not measured since)."""
        s, g = self._s, self._params.geometry
        known = self._odometry.state.measured
        tel = inp.telemetry
        if not inp.link_up or tel is None:
            return known
        before = self._odometry.pose
        if inp.earlier:  # the pose follows every sample; speeds span the whole tick
            self._odometry.advance(
                [(*g.wheel_counts(e.left, e.right), e.mcu_us) for e in inp.earlier])
        left, right = g.wheel_counts(tel.left, tel.right)
        was = max(abs(s.measured[0]), abs(s.measured[1]))  # before this tick's samples
        upd = self._odometry.update(left, right, tel.mcu_us)
        s.counts = (left, right)
        s.measured = (upd.w_left, upd.w_right)
        s.last_telemetry_now = inp.now
        # A jump, not a speed: a wheel already turning fast (coasting down after an experiment
        # at its motor's speed) is no glitch at the speed it had.
        bound = MAX_WHEEL_SPEED if s.tune is not None else max(
            self._glitch_bound, GLITCH_MARGIN * was)
        if max(abs(upd.w_left), abs(upd.w_right)) > bound:
            # No wheel turns so fast: a count jump, or samples microseconds apart. As a speed
            # it seeded the limiter and the PIDs' reference model on a resume, and an idle
            # robot drove at full PWM for five ticks. Re-anchored as after a reboot instead:
            # held at PWM 0 until two samples measure a speed again.
            self._odometry.reset(before)
            s.measured = (0.0, 0.0)
            events.append(Event("fault", f"wheel speeds {upd.w_left:.3g}, {upd.w_right:.3g} "
                                f"rad/s (beyond {bound:.3g}) are no measurement (an encoder "
                                "glitch?): odometry re-anchored, pose kept, wheels held"))
        return known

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
                s.measured = (0.0, 0.0)  # not a speed any more: nothing measures it
                if not inp.link_up:
                    # A new connection may meet a device that restarted unseen: keep the pose,
                    # forget the references. A pause on the same connection keeps them (its
                    # reboots are seen, by the epoch), so the travel over the gap counts.
                    self._odometry.reset(self._odometry.pose)
        s.link_ok = ok
        return ok
