"""robotd.core.controller: one control tick, closed loop on a motor + encoder plant (here)."""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from robotd.core.controller import (
    CmdVel,
    Command,
    Controller,
    ControllerParams,
    Goal,
    Stop,
    Telemetry,
    TickInput,
    TickOutput,
    Tune,
)
from robotd.core.limits import BodyLimiter
from robotd.core.params import GoalParams
from robotd.core.pid import PidParams
from robotd.core.tick_io import TuneAlive

T = 0.1

# --- a plant written for these tests (the real simulator lives in robotd.sim) ----------------


@dataclass
class Motor:
    """First-order DC motor speed model with a deadband, integrated exactly per substep."""

    gain: float = 0.0911  # rad/s per PWM above the deadband
    tau: float = 0.07  # s
    deadband: float = 25.0  # PWM
    speed: float = 0.0
    angle: float = 0.0

    def step(self, pwm: float, dt: float) -> None:
        pwm = max(-255.0, min(255.0, pwm))
        target = self.gain * math.copysign(max(0.0, abs(pwm) - self.deadband), pwm)
        a = math.exp(-dt / self.tau)
        self.angle += target * dt + (self.speed - target) * self.tau * (1 - a)
        self.speed = target + (self.speed - target) * a


@dataclass
class Robot:
    radius: float = 0.033
    track: float = 0.16
    cpr: int = 374
    mirror_left: bool = False  # left motor and encoder wired backwards
    left: Motor = field(default_factory=Motor)
    right: Motor = field(default_factory=Motor)
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    us: int = 4_000_000_000  # close to the uint32 wrap on purpose

    def step(self, pwm_l: int, pwm_r: int, dt: float = T, substeps: int = 10) -> None:
        h = dt / substeps
        for _ in range(substeps):
            a_l, a_r = self.left.angle, self.right.angle
            self.left.step(pwm_l if not self.mirror_left else -pwm_l, h)
            self.right.step(pwm_r, h)
            d_l = (self.left.angle - a_l) * self.radius
            d_r = (self.right.angle - a_r) * self.radius
            d, dth = (d_l + d_r) / 2, (d_r - d_l) / self.track
            self.x += d * math.cos(self.theta + dth / 2)
            self.y += d * math.sin(self.theta + dth / 2)
            self.theta += dth
        self.us = (self.us + round(dt * 1e6)) % (1 << 32)

    def telemetry(self) -> Telemetry:
        k = self.cpr / (2 * math.pi)
        left = math.floor(self.left.angle * k)
        return Telemetry(
            self.us, -left if self.mirror_left else left, math.floor(self.right.angle * k)
        )


Script = Callable[[int, float], Sequence[Command]]


def run(
    script: Script,
    ticks: int,
    params: ControllerParams | None = None,
    robot: Robot | None = None,
    link: Callable[[int], bool] = lambda k: True,
) -> tuple[Robot, list[TickInput], list[TickOutput]]:
    """Closed loop: tick k at now = k*T, the plant then runs T with the tick's PWM."""
    ctl, robot = Controller(params), robot if robot is not None else Robot()
    inputs, outputs = [], []
    for k in range(ticks):
        now = k * T
        up = link(k)
        inp = TickInput(now, robot.telemetry() if up else None, up, tuple(script(k, now)))
        out = ctl.tick(inp)
        inputs.append(inp)
        outputs.append(out)
        robot.step(out.pwm_left, out.pwm_right) if up else robot.step(0, 0)
    return robot, inputs, outputs


def cmd_for(seconds: float, v: float, w: float = 0.0, release: bool = False) -> Script:
    """cmd_vel (v, w) every tick for ``seconds``; with ``release`` a final (0, 0), as a teleop
    sends when the key is let go (otherwise the deadman ends it cmd_timeout later)."""

    def script(k: int, now: float) -> list[Command]:
        if now < seconds - 1e-9:
            return [CmdVel(v, w, now)]
        return [CmdVel(0.0, 0.0, now)] if release and now < seconds + T / 2 else []

    return script


def events(outputs: Sequence[TickOutput], kind: str) -> list[tuple[int, str]]:
    return [(k, e.detail) for k, o in enumerate(outputs) for e in o.events if e.kind == kind]


# --- closed loop -----------------------------------------------------------------------------


def test_straight_line_0_2_m_s_for_2_s_moves_about_0_4_m() -> None:
    robot, _, out = run(cmd_for(2.0, 0.2, release=True), 40)
    assert robot.x == pytest.approx(0.4, abs=0.04)
    assert abs(robot.y) < 0.01 and abs(robot.theta) < 0.05
    # the controller's odometry agrees with the plant's true pose
    assert out[-1].x == pytest.approx(robot.x, abs=0.01)
    # steady state: both wheels track 0.2/0.033 rad/s
    mid = out[12]
    assert mid.mode == "velocity" and mid.limited_v == 0.2
    assert mid.left.target == pytest.approx(0.2 / 0.033)
    assert mid.left.measured == pytest.approx(mid.left.target, abs=0.5)
    # after the deadman it comes to rest with PWM exactly 0
    assert out[-1].mode == "idle" and (out[-1].pwm_left, out[-1].pwm_right) == (0, 0)
    assert not events(out, "cmd_timeout")  # a released (0, 0) command expiring is no news


def test_turning_in_place() -> None:
    robot, _, out = run(cmd_for(2.0, 0.0, 1.0, release=True), 40)
    assert robot.theta == pytest.approx(2.0, abs=0.2)
    assert math.hypot(robot.x, robot.y) < 0.01
    assert out[12].left.target == pytest.approx(-out[12].right.target)
    assert out[-1].theta == pytest.approx(robot.theta, abs=0.05)


def test_deadman_stops_after_cmd_timeout() -> None:
    robot, _, out = run(lambda k, now: [CmdVel(0.2, 0.0, now)] if k == 0 else [], 30)
    modes = [o.mode for o in out]
    assert modes[:6] == ["velocity"] * 6  # 0.0 .. 0.5 s: within cmd_timeout
    assert modes[6:] == ["idle"] * 24
    assert events(out, "cmd_timeout") == [(6, "no cmd_vel for 0.5 s")]
    assert out[-1].pwm_left == out[-1].pwm_right == 0
    assert abs(robot.left.speed) < 1e-9


def test_at_rest_pwm_is_exactly_zero_and_no_integrator_creep() -> None:
    _, _, out = run(lambda k, now: [], 50)
    assert all(o.pwm_left == o.pwm_right == 0 for o in out)
    assert all(o.left.i == 0.0 for o in out)


def test_stop_beats_everything_and_is_held() -> None:
    def script(k: int, now: float) -> list[Command]:
        if k < 10:
            return [CmdVel(0.3, 0.5, now)]
        if k == 10:
            return [CmdVel(0.3, 0.5, now), Stop(now)]  # stop after, in the same tick
        if 11 <= k < 20:
            return [Goal(1.0, 1.0, None, now)] if k == 12 else []
        return []

    _, _, out = run(script, 20)
    assert out[10].mode == "stop" and (out[10].pwm_left, out[10].pwm_right) == (0, 0)
    assert out[10].limited_v == 0.0  # immediate, not ramped
    assert [o.mode for o in out[10:12]] == ["stop", "stop"]
    assert out[12].mode == "goal"  # a goal releases it


def test_stop_held_until_new_command_and_stop_aborts_goal() -> None:
    def script(k: int, now: float) -> list[Command]:
        return {0: [Goal(2.0, 0.0, None, now)], 5: [Stop(now)], 15: [CmdVel(0.1, 0, now)]}.get(
            k, []
        )

    _, _, out = run(script, 20)
    assert [o.mode for o in out[5:15]] == ["stop"] * 10
    assert all(o.pwm_left == o.pwm_right == 0 for o in out[5:15])
    assert events(out, "goal_aborted") == [(5, "stopped")]
    assert out[15].mode == "velocity"


def test_link_down_zeroes_pwm_drops_goal_and_resets_pids() -> None:
    def script(k: int, now: float) -> list[Command]:
        return [Goal(2.0, 0.0, None, now)] if k == 0 else []

    _, _, out = run(script, 30, link=lambda k: not 10 <= k < 15)
    assert all(o.mode == "link_down" and o.pwm_left == o.pwm_right == 0 for o in out[10:15])
    assert all(o.left.i == o.left.p == 0.0 for o in out[10:15])
    assert events(out, "goal_aborted") == [(10, "link down")]
    assert events(out, "link_down") == [(10, "link down")]
    assert [k for k, _ in events(out, "link_up")] == [0, 15]
    assert out[20].mode == "idle"  # the goal stays dropped


def test_telemetry_timeout_is_link_down() -> None:
    ctl = Controller(ControllerParams(telemetry_timeout=0.25))
    robot = Robot()
    assert ctl.tick(TickInput(0.0, robot.telemetry())).mode == "idle"
    out = [ctl.tick(TickInput(k * T, None, True, (CmdVel(0.2, 0, k * T),))) for k in range(1, 6)]
    assert [o.mode for o in out] == ["velocity"] * 2 + ["link_down"] * 3
    assert out[2].events[-1].kind == "link_down" and out[2].events[-1].detail == (
        "telemetry timeout"
    )


def test_no_telemetry_yet_means_motors_off() -> None:
    ctl = Controller()
    out = ctl.tick(TickInput(0.0, None, True, (CmdVel(0.2, 0.0, 0.0),)))
    assert (out.mode, out.pwm_left, out.pwm_right) == ("link_down", 0, 0)


@pytest.mark.parametrize(
    ("method", "theta"), [("polar", None), ("polar", math.pi / 2), ("course", None)]
)
def test_goal_reached_event_once(method: str, theta: float | None) -> None:
    params = ControllerParams(goal=GoalParams(method=method))

    def script(k: int, now: float) -> list[Command]:
        return [Goal(0.5, 0.3, theta, now)] if k == 0 else []

    robot, _, out = run(script, 120, params)
    reached = events(out, "goal_reached")
    assert len(reached) == 1
    k = reached[0][0]
    assert out[k].goal is not None and out[k].goal.distance <= 0.02
    assert math.hypot(out[k].x - 0.5, out[k].y - 0.3) <= 0.02
    if theta is not None:
        assert abs(math.remainder(out[k].theta - theta, 2 * math.pi)) <= 0.05
    assert out[-1].mode == "idle" and out[-1].pwm_left == out[-1].pwm_right == 0
    assert math.hypot(robot.x - 0.5, robot.y - 0.3) < 0.05
    assert events(out, "goal_accepted") == [(0, f"x=0.5 y=0.3 theta={theta!r}")]
    assert not events(out, "goal_aborted")


def test_a_goal_that_moves_nothing_is_aborted_after_progress_timeout() -> None:
    """Both wheels blocked (no speed whatever the PWM): the goal pushes for progress_timeout,
    then gives up, instead of taking full PWM for ever as it did."""
    params = ControllerParams(goal=GoalParams(progress_timeout=2.0))
    blocked = Robot(left=Motor(gain=0.0), right=Motor(gain=0.0))

    def script(k: int, now: float) -> list[Command]:
        return [Goal(1.0, 0.0, None, now)] if k == 0 else []

    _, _, out = run(script, 40, params, blocked)
    assert abs(out[15].pwm_left) == 255  # pushing against the block, the integrators wound up
    (aborted,) = events(out, "goal_aborted")
    assert aborted == (21, "no progress: came less than 0.02 m closer in 2.0 s")
    assert all(o.mode == "idle" for o in out[21:])
    # the limiter ramps the demand down (0.2 s), as after any goal's end; then PWM 0 is held
    assert all(o.pwm_left == o.pwm_right == 0 for o in out[23:])


@pytest.mark.parametrize(("method", "theta"), [
    ("course", None), ("polar", None), ("polar", 0.0), ("polar", math.pi / 2), ("polar", -2.5)])
@pytest.mark.parametrize("goal", [(1.0, 0.0), (-0.5, 0.8), (0.3, -1.2)])
@pytest.mark.parametrize("blocked", ["left", "right"])
def test_a_goal_circling_around_one_blocked_wheel_is_aborted(
        method: str, theta: float | None, goal: tuple[float, float], blocked: str) -> None:
    """The free wheel pivots the robot about the blocked one: it moves, and its distance and
    heading errors take turns at improving, but neither beats its best for long."""
    params = ControllerParams(goal=GoalParams(method=method, progress_timeout=2.0))
    robot = Robot(**{blocked: Motor(gain=0.0)})

    def script(k: int, now: float) -> list[Command]:
        return [Goal(*goal, theta, now)] if k == 0 else []

    _, _, out = run(script, 300, params, robot)
    (aborted,) = events(out, "goal_aborted")
    assert aborted[1].startswith("no progress") and aborted[0] < 150, aborted
    assert not events(out, "goal_reached")
    # no more pushing: the limiter's ramp down, the free wheel braked to rest, then PWM 0
    assert all(o.pwm_left == o.pwm_right == 0 for o in out[aborted[0] + 30:])


def test_a_goal_waits_while_the_firmware_does_not_apply_commands() -> None:
    """Held at PWM 0 (the firmware is not applying the host's commands): the goal waits,
    and so does its progress check; once applied again, the goal goes on."""
    params = ControllerParams(goal=GoalParams(progress_timeout=2.0))
    ctl, robot = Controller(params), Robot()
    outs = []
    for k in range(120):
        now = k * T
        applying = not 5 <= k < 60  # 5.5 s of not applying: longer than the timeout
        cmds = (Goal(0.5, 0.0, None, now),) if k == 0 else ()
        out = ctl.tick(TickInput(now, robot.telemetry(), True, cmds, firmware_applying=applying))
        outs.append(out)
        robot.step(out.pwm_left, out.pwm_right) if applying else robot.step(0, 0)
    assert not events(outs, "goal_aborted")
    assert events(outs, "goal_reached")


def test_a_blocked_goal_is_aborted_even_if_the_firmware_verdict_flaps() -> None:
    """The check pauses while the firmware does not apply the commands: stretches of applied
    commands shorter than the timeout still add up to it."""
    params = ControllerParams(goal=GoalParams(progress_timeout=2.0))
    ctl, blocked = Controller(params), Robot(left=Motor(gain=0.0), right=Motor(gain=0.0))
    aborted = None
    for k in range(200):
        applying = k % 30 < 15  # 1.5 s applied, 1.5 s not, ...
        cmds = (Goal(1.0, 0.0, None, k * T),) if k == 0 else ()
        out = ctl.tick(TickInput(k * T, blocked.telemetry(), True, cmds,
                                 firmware_applying=applying))
        if any(e.kind == "goal_aborted" for e in out.events):
            aborted = k
            break
    assert aborted is not None and 35 <= aborted <= 50  # 2 s of applied time: the 2nd stretch


def test_a_goal_that_moves_the_robot_slowly_keeps_going() -> None:
    """Progress is coming progress_distance closer (or progress_angle) within the timeout: a
    weak motor reaching the goal slowly is not aborted."""
    params = ControllerParams(goal=GoalParams(progress_timeout=1.0))
    weak = Robot(left=Motor(gain=0.01), right=Motor(gain=0.01))

    def script(k: int, now: float) -> list[Command]:
        return [Goal(0.3, 0.0, None, now)] if k == 0 else []

    _, _, out = run(script, 300, params, weak)
    assert not events(out, "goal_aborted")
    assert events(out, "goal_reached")


def test_goal_progress_survives_export_and_restore() -> None:
    params = ControllerParams(goal=GoalParams(progress_timeout=2.0))
    blocked = Robot(left=Motor(gain=0.0), right=Motor(gain=0.0))
    ctl = Controller(params)
    ctl.tick(TickInput(0.0, blocked.telemetry(), True, (Goal(1.0, 0.0, None, 0.0),)))
    for k in range(1, 10):
        ctl.tick(TickInput(k * T, blocked.telemetry()))
    state = json.loads(json.dumps(ctl.export_state()))
    assert state["goal_progress"] == {"distance": 1.0, "heading_error": None, "since": 0.0}
    again = Controller.restore(params, state)
    for k in range(10, 25):
        a = ctl.tick(TickInput(k * T, blocked.telemetry()))
        b = again.tick(TickInput(k * T, blocked.telemetry()))
        assert a == b
    assert again.state.goal is None  # aborted at the same tick as the original
    # a state written before the check restores with none, which the next tick starts
    old = {k: v for k, v in state.items() if k != "goal_progress"}
    older = Controller.restore(params, old)
    assert older.state.goal_progress is None
    older.tick(TickInput(1.0, blocked.telemetry()))
    assert older.state.goal_progress == (1.0, None, 1.0)


def test_cmd_vel_replaces_goal_and_goal_replaces_velocity() -> None:
    def script(k: int, now: float) -> list[Command]:
        return {
            0: [CmdVel(0.1, 0.0, now)],
            2: [Goal(1.0, 0.0, None, now)],
            4: [Goal(-1.0, 0.0, None, now)],
            6: [CmdVel(0.1, 0.0, now)],
        }.get(k, [])

    _, _, out = run(script, 8)
    assert [o.mode for o in out[:8]] == ["velocity"] * 2 + ["goal"] * 4 + ["velocity"] * 2
    assert events(out, "goal_aborted") == [
        (4, "preempted by a new goal"),
        (6, "preempted by cmd_vel"),
    ]


def test_limits_applied_and_visible() -> None:
    _, _, out = run(cmd_for(3.0, 5.0, -30.0), 25)
    assert all(o.cmd_v == 5.0 and o.cmd_w == -30.0 for o in out[:25])
    # default limits: |v| <= 0.5 m/s at <= 1 m/s^2; |w| <= 4 rad/s at <= 8 rad/s^2
    # the first sample measures no speed yet: held; the second resumes from it, at rest
    assert (out[0].pwm_left, out[0].pwm_right, out[0].limited_v) == (0, 0, 0.0)
    assert out[1].limited_v == pytest.approx(0.1) and out[1].limited_w == pytest.approx(-0.8)
    assert max(o.limited_v for o in out) == 0.5 and min(o.limited_w for o in out) == -4.0
    for a, b in itertools.pairwise(out):
        assert abs(b.limited_v - a.limited_v) <= 0.1 + 1e-12
    assert all(abs(o.pwm_left) <= 255 and abs(o.pwm_right) <= 255 for o in out)


def test_saturation_visible() -> None:
    # no limits at all: 3 m/s is beyond the motors (~21 rad/s * 0.033 m = 0.7 m/s)
    params = ControllerParams(limits=BodyLimiter())  # a {} section keeps the default limits
    _, _, out = run(cmd_for(1.0, 3.0), 8, params)
    assert out[5].left.saturated and out[5].pwm_left == 255 and out[5].limited_v == 3.0


def test_max_wheel_speed_scales_both_wheels() -> None:
    params = ControllerParams(max_wheel_speed=5.0)
    _, _, out = run(cmd_for(3.0, 0.4, 1.0), 20, params)
    o = out[-1]
    assert max(abs(o.left.target), abs(o.right.target)) == pytest.approx(5.0)
    v, w = o.limited_v, o.limited_w
    wl, wr = (v - 0.08 * w) / 0.033, (v + 0.08 * w) / 0.033
    assert o.left.target / o.right.target == pytest.approx(wl / wr)


def test_inverted_left_side_drives_the_same() -> None:
    params = ControllerParams(geometry={"invert_left": True})
    straight, _, out_ref = run(cmd_for(1.5, 0.2, 0.3), 20)
    mirrored, _, out = run(cmd_for(1.5, 0.2, 0.3), 20, params, Robot(mirror_left=True))
    assert (mirrored.x, mirrored.y, mirrored.theta) == pytest.approx(
        (straight.x, straight.y, straight.theta)
    )
    assert [o.pwm_left for o in out] == [-o.pwm_left for o in out_ref]
    assert [o.left.pwm for o in out] == [o.left.pwm for o in out_ref]


# --- robustness ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        CmdVel(math.nan, 0.0, 0.5),
        CmdVel(0.1, math.inf, 0.5),
        CmdVel(0.1, 0.1, math.nan),
        Goal(math.nan, 0.0, None, 0.5),
        Goal(1.0, 0.0, -math.inf, 0.5),
        Stop(math.nan),
        CmdVel("fast", 0.0, 0.5),  # type: ignore[arg-type]
        # a gain beyond MAX_GAIN: no P-only PID can be built (found by the property test below)
        Tune("left", "ultimate", 1.0, 1.0, 1.0, 0.5, 10001.0),
    ],
)
def test_non_finite_command_rejected_motors_unchanged(bad: Command) -> None:
    base = cmd_for(2.0, 0.2)
    _, _, ref = run(base, 15)
    _, _, got = run(lambda k, now: [*base(k, now), bad] if k == 5 else base(k, now), 15)
    assert [e.kind for e in got[5].events] == ["rejected"]
    assert [(o.pwm_left, o.pwm_right, o.mode) for o in got] == [
        (o.pwm_left, o.pwm_right, o.mode) for o in ref
    ]


finite_or_not = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 10), st.just(0.0)
)
tunes = st.builds(
    Tune,
    st.sampled_from(["left", "right", "both"]),
    st.sampled_from(["step", "relay", "ultimate", "chirp"]),
    finite_or_not,
    st.one_of(st.floats(0, 300), finite_or_not),
    st.floats(0, 2) | finite_or_not,
    st.floats(0, 5),
    st.none() | finite_or_not,
    st.floats(0, 1) | finite_or_not,
    st.none() | finite_or_not,
)
commands = st.one_of(
    st.builds(CmdVel, finite_or_not, finite_or_not, st.floats(0, 5)),
    st.builds(Goal, finite_or_not, finite_or_not, st.none() | finite_or_not, st.floats(0, 5)),
    st.builds(Stop, st.floats(0, 5)),
    tunes,
)


@settings(max_examples=60, deadline=None)
@given(script=st.lists(st.lists(commands, max_size=3), min_size=1, max_size=25))
def test_pwm_always_int_within_limits(script: list[list[Command]]) -> None:
    _, inputs, out = run(lambda k, now: script[k] if k < len(script) else [], len(script) + 5)
    replay = Controller()
    assert [replay.tick(i) for i in inputs] == out
    for o in out:
        for pwm in (o.pwm_left, o.pwm_right):
            assert isinstance(pwm, int) and -255 <= pwm <= 255
        assert all(math.isfinite(x) for x in (o.x, o.y, o.theta, o.limited_v, o.limited_w))


def test_bad_tick_input_named() -> None:
    with pytest.raises(ValueError, match="now"):
        TickInput(math.nan)
    with pytest.raises(ValueError, match="mcu_us"):
        Telemetry(-1, 0, 0)
    with pytest.raises(ValueError, match="left"):
        Telemetry(0, 1 << 31, 0)
    with pytest.raises(TypeError, match="right"):
        Telemetry(0, 0, 1.5)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "field_name"),
    [
        ({"cmd_timeout": 0.0}, "cmd_timeout"),
        ({"period": math.nan}, "period"),
        ({"geometry": {"radius": -1.0}}, "geometry.radius"),
        ({"pid_left": {"kp": math.inf}}, "pid_left.kp"),
        ({"limits": {"linear": {"max_velocity": -1.0}}}, "max_velocity"),
        ({"goal": {"method": "teleport"}}, "goal.method"),
        ({"pwm_max": 0}, "pwm_max"),
        ({"speed": 3}, "speed"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict[str, object], field_name: str) -> None:
    with pytest.raises(ValidationError, match=field_name):
        ControllerParams(**kwargs)


# --- pure and deterministic ------------------------------------------------------------------


def mixed_script(k: int, now: float) -> list[Command]:
    return {
        0: [CmdVel(0.25, 0.4, now)],
        3: [CmdVel(0.25, 0.4, now)],
        6: [CmdVel(0.3, -0.2, now)],
        16: [Goal(0.2, 0.5, 1.0, now)],
        40: [Stop(now)],
        44: [CmdVel(-0.1, 0.0, now)],
    }.get(k, [])


def test_replay_is_bit_identical() -> None:
    _, inputs, outputs = run(mixed_script, 50, link=lambda k: k != 30)
    replayed = Controller()
    assert [replayed.tick(i) for i in inputs] == outputs
    # and through JSON, as in a log
    wire = [json.loads(json.dumps(i.to_dict())) for i in inputs]
    again = Controller()
    assert [again.tick(TickInput.from_dict(d)).to_dict() for d in wire] == [
        o.to_dict() for o in outputs
    ]


def test_params_change_in_input_replays_and_is_bumpless() -> None:
    new = ControllerParams(
        pid_left=PidParams(kp=6.0, ki=80.0, ff_static=25, ff_velocity=11),
        pid_right=PidParams(kp=6.0, ki=80.0, ff_static=25, ff_velocity=11),
    )

    ctl, robot = Controller(), Robot()
    inputs, pwms = [], []
    for k in range(25):
        inp = TickInput(
            k * T, robot.telemetry(), True, (CmdVel(0.2, 0.0, k * T),), new if k == 15 else None
        )
        out = ctl.tick(inp)
        inputs.append(inp)
        pwms.append(out.pwm_left)
        robot.step(out.pwm_left, out.pwm_right)
        if k == 15:
            assert [e.kind for e in out.events] == ["config_applied"]
            assert ctl.params == new
    assert abs(pwms[15] - pwms[14]) <= 5  # no jump at the change (only measurement noise)
    again = Controller()
    json_inputs = [TickInput.from_dict(json.loads(json.dumps(i.to_dict()))) for i in inputs]
    assert [again.tick(i).pwm_left for i in json_inputs] == pwms


floats_any = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=100, deadline=None)
@given(
    now=st.floats(allow_nan=False, allow_infinity=False),
    tel=st.none()
    | st.builds(
        Telemetry,
        st.integers(0, 2**32 - 1),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
    ),
    link=st.booleans(),
    cmds=st.lists(
        st.one_of(
            st.builds(CmdVel, floats_any, floats_any, floats_any),
            st.builds(Goal, floats_any, floats_any, st.none() | floats_any, floats_any),
            st.builds(Stop, floats_any),
            st.builds(
                Tune,
                st.text(max_size=8),
                st.text(max_size=8),
                floats_any,
                floats_any,
                floats_any,
                floats_any,
                st.none() | floats_any,
                floats_any,
                st.none() | floats_any,
            ),
        ),
        max_size=4,
    ),
)
def test_tick_input_round_trip_bit_exact(now, tel, link, cmds) -> None:
    inp = TickInput(now, tel, link, tuple(cmds))
    d = inp.to_dict()
    back = TickInput.from_dict(json.loads(json.dumps(d, allow_nan=False)))
    assert json.dumps(back.to_dict()) == json.dumps(d)
    # floats exactly, NaN included (compared by their bit patterns)
    assert repr(back) == repr(inp)


def test_round_trip_with_params() -> None:
    inp = TickInput(1.25, Telemetry(7, -3, 5), True, (Stop(1.2),), ControllerParams(period=0.05))
    assert TickInput.from_dict(json.loads(json.dumps(inp.to_dict()))) == inp


def test_two_controllers_same_inputs_same_outputs() -> None:
    _, inputs, _ = run(mixed_script, 30)
    a, b = Controller(), Controller()
    for i in inputs:
        assert a.tick(i) == b.tick(i)
    assert a.state == b.state


def test_commands_beyond_any_robots_range_are_rejected_not_raised() -> None:
    """With no velocity limit, a finite 1e307 made infinite wheel targets and the tick raised;
    a goal at 1.7e308 held an infinite distance that a restored state refused."""

    ctl = Controller(ControllerParams(limits=BodyLimiter()))
    out = ctl.tick(TickInput(0.1, Telemetry(100_000, 0, 0), True,
                             (CmdVel(1e307, 0.0, 0.1), Goal(1.7e308, -1.7e308, None, 0.1))))
    rejected = [e.detail for e in out.events if e.kind == "rejected"]
    assert len(rejected) == 2 and "beyond 10 m/s" in rejected[0] and "beyond 1e+06 m" in rejected[1]
    assert out.mode == "idle" and (out.pwm_left, out.pwm_right) == (0, 0)
    Controller.restore(ctl.params, ctl.export_state())  # a state that can be restored


@pytest.mark.parametrize("goal", [{"polar": {"position_tolerance": 0.0}},
                                  {"polar": {"heading_tolerance": 1e-4}},
                                  {"course": {"position_tolerance": 0.0}}])
def test_a_tolerance_under_what_odometry_resolves_is_refused(goal: dict[str, object]) -> None:
    """A tolerance of 0 is never met: the robot dithered at the goal until its progress check
    aborted it, 10 s later."""
    with pytest.raises(ValueError, match="tolerance"):
        ControllerParams.model_validate({"goal": goal})


def test_a_speed_no_wheel_reaches_is_a_glitch_not_a_reason_to_drive() -> None:
    """Samples 1 us apart with 1000 counts read 16.8e6 rad/s; right after a re-anchor that
    speed seeded the limiter (limited_v 0.5 in idle) and the PIDs' reference model: an idle
    robot at rest got PWM 192, 255, -255, -255, -255."""
    ctl = Controller(ControllerParams())
    samples = [(0, 0, 0), (1, 1000, 1000)] + [(k * 100_000, 1000, 1000) for k in range(1, 12)]
    outs = [ctl.tick(TickInput(0.1 * (i + 1), Telemetry(us, left, right)))
            for i, (us, left, right) in enumerate(samples)]
    assert [(o.pwm_left, o.pwm_right) for o in outs] == [(0, 0)] * len(outs)
    faults = [e.detail for o in outs for e in o.events if e.kind == "fault"]
    assert len(faults) == 1 and "no measurement" in faults[0], faults
    assert abs(outs[-1].x) < 1e-9  # the glitch's 1000 counts are not travel either


def test_a_count_spike_beyond_what_the_limits_command_is_a_glitch() -> None:
    """One sample 3000 counts high read 484 rad/s, under the old 1000 rad/s bound, on wheels
    the default limits drive at 25 rad/s at most: PWM -255, then +255 for a second, and the
    robot swung 50 degrees while told to drive straight."""
    params = ControllerParams()
    assert 70 < params.glitch_wheel_speed() < 80  # 3 x (0.5 + 4 x 0.08) / 0.033

    def drive(spike_at: int | None) -> tuple[list[int], list[str], float]:
        ctl = Controller(params)
        pwms, faults = [], []
        for i in range(40):
            counts = 30 * i  # 5 rad/s, what 0.166 m/s asks of the wheels
            spike = 3000 if i == spike_at else 0
            out = ctl.tick(TickInput(0.1 * (i + 1), Telemetry(i * 100_000, counts + spike, counts),
                                     True, (CmdVel(0.166, 0.0, 0.1 * (i + 1)),)))
            pwms.append(out.pwm_left)
            faults += [e.detail for e in out.events if e.kind == "fault"]
        return pwms, faults, out.theta

    calm, none, _ = drive(None)
    pwms, faults, theta = drive(20)
    assert none == [] and len(faults) == 1 and "beyond 74.5" in faults[0], faults
    assert pwms[20] == 0  # held on the glitch, re-anchored on it
    assert max(map(abs, pwms)) <= max(map(abs, calm)) < 200, (pwms, calm)
    assert abs(theta) < 1e-9  # the 3000 counts are no travel either


def test_a_pushed_robot_and_an_experiment_are_no_glitch() -> None:
    """Tight limits would make a robot pushed at 1.5 m/s a glitch: a wheel at 2 m/s is the
    floor. An experiment (a tune, the wiring check) keeps the physical bound."""
    tight = ControllerParams.model_validate(
        {"limits": {"linear": {"max_velocity": 0.1}, "angular": {"max_velocity": 0.5}}})
    assert tight.glitch_wheel_speed() == pytest.approx(2.0 / 0.033)
    unlimited = ControllerParams(limits=BodyLimiter())
    assert unlimited.glitch_wheel_speed() == 1000.0
    capped = ControllerParams(max_wheel_speed=10.0)
    assert capped.glitch_wheel_speed() == pytest.approx(2.0 / 0.033)  # max(30, 60.6)


def test_a_wheel_wired_backwards_is_not_held_at_full_pwm_once_the_command_ends() -> None:
    """An encoder with A and B swapped: the speed loop's feedback has the wrong sign. After a
    cmd_vel ended, the loop holding 0 rad/s in idle drove that wheel at PWM 255 for ever."""
    ctl = Controller(ControllerParams())
    speed = [0.0, 0.0]  # rad/s, each wheel: a first-order motor, 0.082 rad/s per PWM, 70 ms
    counts = [0.0, 0.0]
    pwms = []
    for i in range(60):
        now = 0.1 * (i + 1)
        for k in range(2):
            counts[k] += speed[k] * 0.1 * 374 / (2 * math.pi)
        commands = (CmdVel(0.1, 0.0, now),) if now <= 2.0 else ()
        out = ctl.tick(TickInput(now, Telemetry(i * 100_000, -round(counts[0]), round(counts[1])),
                                 True, commands))
        pwms.append((out.mode, out.pwm_left))
        for k, pwm in enumerate((out.pwm_left, out.pwm_right)):
            speed[k] += (0.082 * pwm - speed[k]) * min(1.0, 0.1 / 0.07)
    assert max(abs(p) for _, p in pwms[:20]) == 255  # the runaway, while commanded
    rest = [p for mode, p in pwms[30:]]
    assert {mode for mode, _ in pwms[30:]} == {"idle"} and rest == [0] * len(rest), pwms


def test_a_wheel_coasting_after_a_fast_experiment_is_no_glitch() -> None:
    """A step to 100 rad/s (a target the daemon takes) ended; the next tick measured the
    coasting wheel at 80 rad/s, beyond the 74.5 rad/s bound outside experiments: a false
    "encoder glitch?" fault, and that tick's travel lost from the odometry."""
    robot = Robot(left=Motor(gain=0.5, tau=0.2), right=Motor(gain=0.5, tau=0.2))
    ctl = Controller(ControllerParams())
    faults, peak = [], 0.0
    for k in range(60):
        now = k * T
        cmds = (Tune("left", "step", 100.0, 255.0, 2.0, now),) if k == 1 else (TuneAlive(now),)
        out = ctl.tick(TickInput(now, robot.telemetry(), True, cmds))
        faults += [e.detail for e in out.events if e.kind == "fault"]
        peak = max(peak, out.left.measured)
        robot.step(out.pwm_left, out.pwm_right)
    assert peak > 90  # it ran beyond the bound outside experiments
    assert faults == []
