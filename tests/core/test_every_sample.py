"""Odometry from every telemetry sample of a tick (TickInput.earlier, from TelemetryBatch).

The pose integrates each sample; the wheel speeds the PIDs see are still measured over the whole
tick, so control is unchanged and only the pose gets better where wheel speeds change within a
tick."""

from __future__ import annotations

import math

import pytest

from robotd.core.controller import CmdVel, Controller, ControllerParams, Telemetry, TickInput
from robotd.core.odometry import (
    OdometryGeometry,
    OdometryState,
    Pose,
    odometry_advance,
    odometry_step,
)
from tests.core.test_controller import Robot, T

SAMPLES_PER_TICK = 5


def closed_loop(every_sample: bool, cpr: int = 374, ticks: int = 100) -> tuple[list, float]:
    """A curvy cmd_vel (the turn rate changes every tick), the plant sampled every 20 ms; the
    PWM of every tick and the endpoint error against the plant's true position, compared at
    the instant of the last sample."""
    params = ControllerParams.model_validate(
        {"geometry": {"counts_per_rev_left": cpr, "counts_per_rev_right": cpr}})
    ctl, robot = Controller(params), Robot(cpr=cpr)
    earlier: list[Telemetry] = []
    pwms = []
    for k in range(ticks + 1):
        now = k * T
        w = 1.5 * math.sin(2 * math.pi * now / 4)
        inp = TickInput(now, robot.telemetry(), True, (CmdVel(0.2, w, now),),
                        earlier=tuple(earlier) if every_sample else ())
        out = ctl.tick(inp)
        if k == ticks:
            return pwms, math.hypot(out.x - robot.x, out.y - robot.y)
        pwms.append((out.pwm_left, out.pwm_right))
        earlier = []
        for j in range(SAMPLES_PER_TICK):
            robot.step(out.pwm_left, out.pwm_right, T / SAMPLES_PER_TICK, substeps=4)
            if j < SAMPLES_PER_TICK - 1:
                earlier.append(robot.telemetry())
    raise AssertionError("unreachable")


def test_every_sample_gives_the_same_pwm_and_a_better_pose() -> None:
    pwm_newest, error_newest = closed_loop(every_sample=False)
    pwm_all, error_all = closed_loop(every_sample=True)
    assert pwm_all == pwm_newest  # the PIDs see speeds over the whole tick either way
    assert error_all < error_newest
    # A fine encoder, so that what is left is the integration over a tick's changing speeds.
    _, fine_newest = closed_loop(every_sample=False, cpr=1_000_000)
    _, fine_all = closed_loop(every_sample=True, cpr=1_000_000)
    assert fine_all < fine_newest / 3, (fine_all, fine_newest)


GEOMETRY = OdometryGeometry(0.033, 0.16, 374.0, 374.0, "exact")


def test_advance_integrates_like_a_step_and_keeps_the_speed_reference() -> None:
    samples = [(0, 0, 0), (20_000, 10, 14), (40_000, 22, 30), (60_000, 30, 50), (80_000, 41, 66)]
    stepped = OdometryState(pose=Pose())
    for us, left, right in samples:
        stepped, _ = odometry_step(GEOMETRY, stepped, left, right, us)
    first = odometry_step(GEOMETRY, OdometryState(pose=Pose()), 0, 0, 0)[0]
    advanced = odometry_advance(GEOMETRY, first, [(lc, rc, us) for us, lc, rc in samples[1:-1]])
    assert odometry_advance(GEOMETRY, first, []) is first
    assert (advanced.v, advanced.w, advanced.ref_us) == (first.v, first.w, 0)
    final, upd = odometry_step(GEOMETRY, advanced, *samples[-1][1:], samples[-1][0])
    assert final.pose == stepped.pose  # bit for bit: the same chords
    # The speeds span the tick: from the reference (t = 0) to the newest sample.
    only_newest, upd_newest = odometry_step(GEOMETRY, first, 41, 66, 80_000)
    assert (upd.w_left, upd.w_right) == (upd_newest.w_left, upd_newest.w_right)
    assert upd.w_left == pytest.approx(2 * math.pi * 41 / 374 / 0.08)
    assert only_newest.pose != final.pose


def test_advance_on_a_fresh_state_initialises_and_reanchors_when_time_goes_back() -> None:
    state = odometry_advance(GEOMETRY, OdometryState(pose=Pose()), [(5, 5, 1000)])
    assert (state.last_us, state.ref_us, state.pose) == (1000, 1000, Pose())
    state = odometry_advance(GEOMETRY, state, [(6, 6, 500)])  # clock went back
    assert state.ref_us == 500 and state.ref_left == 6


@pytest.mark.parametrize("method", ["euler", "midpoint", "exact"])
def test_advance_is_step_by_step_integration_bit_for_bit(method: str) -> None:
    """Through the uint32 clock wrap, the int32 count wrap, fast turns and reversals."""
    geometry = OdometryGeometry(0.033, 0.16, 374.0, 360.0, method)
    samples, us, left, right = [], 2**32 - 50_000, 2**31 - 40, -(2**31) + 30
    for k in range(60):
        us, left, right = us + 20_000, left + (k % 7) - 2, right - (k % 5) * 3 + 4
        samples.append((((left + 2**31) % 2**32) - 2**31, ((right + 2**31) % 2**32) - 2**31,
                        us % 2**32))
    state = odometry_step(geometry, OdometryState(pose=Pose(1.0, -2.0, 3.1)), 0, 0, 0)[0]
    one_by_one = state
    for sample in samples:
        one_by_one = odometry_advance(geometry, one_by_one, [sample])
    stepped = state
    for left_c, right_c, mcu_us in samples:
        stepped, _ = odometry_step(geometry, stepped, left_c, right_c, mcu_us)
    together = odometry_advance(geometry, state, samples)
    assert together.pose == stepped.pose == one_by_one.pose
    assert together.pose != state.pose


def test_tick_input_earlier_round_trips_and_rejects_bad_logs() -> None:
    inp = TickInput(1.0, Telemetry(100, 3, 4), earlier=(Telemetry(60, 1, 2), Telemetry(80, 2, 3)))
    d = inp.to_dict()
    assert d["earlier"] == [[20, 1, 1], [20, 1, 1]]  # steps back from the newest, newest first
    assert TickInput.from_dict(d) == inp
    wrapped = TickInput(1.0, Telemetry(10, -(2**31), 5),
                        earlier=(Telemetry(2**32 - 10, 2**31 - 1, 4),))
    assert wrapped.to_dict()["earlier"] == [[20, -(2**32) + 1, 1]]
    assert TickInput.from_dict(wrapped.to_dict()) == wrapped
    old = {k: v for k, v in d.items() if k != "earlier"}  # a log from before batches
    assert TickInput.from_dict(old).earlier == ()
    for bad in ("abc", 7, [[1, 2]], [["a", 1, 2]], [[1.5, 0, 0]], [[0, 2**40, 0]], [None]):
        with pytest.raises((ValueError, TypeError)):
            TickInput.from_dict({**d, "earlier": bad})
    with pytest.raises(ValueError, match="after a telemetry"):
        TickInput.from_dict({**d, "telemetry": None})
    with pytest.raises(ValueError, match="needs the newest sample"):
        TickInput(1.0, None, earlier=(Telemetry(60, 1, 2),))
