"""Kinematics against the course's own formulas and numbers, plus inverse properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robotd.core.angles import angle_diff, wrap_angle
from robotd.core.kinematics import (
    arm_fk,
    arm_ik_one_link,
    body_velocity,
    body_velocity_from_pulses,
    wheel_angular_speed,
    wheel_speeds,
    wheel_travel,
)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)


# --- D = 2*pi*r/C -----------------------------------------------------------------------------


def test_course_displacement_per_pulse() -> None:
    # Course: r = 5 cm, C = 100 -> D = 2*pi*5/100 = 0.314159... cm for one pulse.
    assert wheel_travel(1, 5.0, 100) == pytest.approx(0.3141592653589793, abs=1e-15)
    assert wheel_travel(1, 5.0, 100) == pytest.approx(math.pi / 10)
    # D_L = 2*pi*r/C_L * N_L: 100 pulses is a tenth of a turn... of 10*pi cm.
    assert wheel_travel(100, 5.0, 100) == pytest.approx(10 * math.pi)
    assert wheel_travel(-100, 5.0, 100) == pytest.approx(-10 * math.pi)
    assert wheel_travel(100, 5.0, 200) == pytest.approx(5 * math.pi)  # finer encoder, C = 200


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((1, 0.0, 100), "radius"),
        ((1, -5.0, 100), "radius"),
        ((1, 5.0, 0), "counts_per_rev"),
        ((float("nan"), 5.0, 100), "pulses"),
        ((1, float("inf"), 100), "radius"),
        (("ten", 5.0, 100), "pulses"),
        (("10", 5.0, 100), "pulses"),
        ((True, 5.0, 100), "pulses"),
    ],
)
def test_wheel_travel_rejects_bad_input(args: tuple[object, ...], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        wheel_travel(*args)  # type: ignore[arg-type]


# --- wheel speeds <-> body velocity ----------------------------------------------------------


def test_wheel_speeds_course_signs() -> None:
    # w_left = (v - b/2 w)/r, w_right = (v + b/2 w)/r; r = 5, b = 20.
    assert wheel_speeds(10.0, 0.0, 5.0, 20.0) == pytest.approx((2.0, 2.0))
    # Turning left (w > 0, counter-clockwise) the right wheel is faster.
    assert wheel_speeds(0.0, 1.0, 5.0, 20.0) == pytest.approx((-2.0, 2.0))
    assert wheel_speeds(10.0, 0.5, 5.0, 20.0) == pytest.approx(((10 - 5) / 5, (10 + 5) / 5))


@given(v=finite, w=finite, r=positive, b=positive)
def test_wheel_speeds_and_body_velocity_are_inverses(
    v: float, w: float, r: float, b: float
) -> None:
    wl, wr = wheel_speeds(v, w, r, b)
    v2, w2 = body_velocity(wl, wr, r, b)
    assert v2 == pytest.approx(v, rel=1e-9, abs=1e-9)
    assert w2 == pytest.approx(w, rel=1e-9, abs=1e-9 * (1 + abs(v) / b))


@given(wl=finite, wr=finite, r=positive, b=positive)
def test_body_velocity_then_wheel_speeds_round_trip(
    wl: float, wr: float, r: float, b: float
) -> None:
    v, w = body_velocity(wl, wr, r, b)
    wl2, wr2 = wheel_speeds(v, w, r, b)
    scale = 1 + abs(wl) + abs(wr)
    assert wl2 == pytest.approx(wl, abs=1e-9 * scale)
    assert wr2 == pytest.approx(wr, abs=1e-9 * scale)


def test_wheel_speeds_rejects_bad_geometry() -> None:
    with pytest.raises(ValueError, match="track"):
        wheel_speeds(1.0, 0.0, 5.0, 0.0)
    with pytest.raises(ValueError, match="radius"):
        body_velocity(1.0, 1.0, -1.0, 20.0)
    with pytest.raises(ValueError, match="w"):
        wheel_speeds(1.0, float("nan"), 5.0, 20.0)


# --- Calculate Pose 2: velocities from pulses -------------------------------------------------


def test_calculate_pose_2_velocities_course_formula() -> None:
    # v = 2*pi*r/C * (N_R + N_L)/2 / dt, w = 2*pi*r/C * (N_R - N_L)/b / dt; r=5, b=20, C=100.
    v, w = body_velocity_from_pulses(200, 100, 5.0, 20.0, 100, 0.1)
    d = 2 * math.pi * 5 / 100
    assert v == pytest.approx(d * (100 + 200) / 2 / 0.1)
    assert w == pytest.approx(d * (100 - 200) / 20 / 0.1)
    assert (v, w) == pytest.approx((150 * math.pi, -5 * math.pi))


def test_calculate_pose_2_separate_resolutions() -> None:
    # C_L = 100, C_R = 200: 200 right pulses travel as far as 100 left ones -> straight line.
    v, w = body_velocity_from_pulses(100, 200, 5.0, 20.0, (100, 200), 1.0)
    assert v == pytest.approx(10 * math.pi)
    assert w == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="counts_per_rev"):
        body_velocity_from_pulses(1, 1, 5.0, 20.0, (100, 100, 100), 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dt"):
        body_velocity_from_pulses(1, 1, 5.0, 20.0, 100, 0.0)


@given(nl=st.integers(-5000, 5000), nr=st.integers(-5000, 5000), dt=st.floats(1e-3, 1.0))
def test_pulse_velocities_agree_with_wheel_speeds(nl: int, nr: int, dt: float) -> None:
    v, w = body_velocity_from_pulses(nl, nr, 5.0, 20.0, 100, dt)
    wl = wheel_angular_speed(nl, 100, dt)
    wr = wheel_angular_speed(nr, 100, dt)
    assert (v, w) == pytest.approx(body_velocity(wl, wr, 5.0, 20.0), rel=1e-12, abs=1e-9)


def test_wheel_angular_speed() -> None:
    # One full revolution (C pulses) in one second is 2*pi rad/s.
    assert wheel_angular_speed(100, 100, 1.0) == pytest.approx(2 * math.pi)
    assert wheel_angular_speed(-50, 100, 0.5) == pytest.approx(-2 * math.pi)
    with pytest.raises(ValueError, match="dt"):
        wheel_angular_speed(1, 100, -0.1)


# --- planar arm -------------------------------------------------------------------------------


def test_arm_fk_one_link_course() -> None:
    # x = r1 cos(theta1), y = r1 sin(theta1)
    assert arm_fk([2.0], [math.pi / 3]) == pytest.approx((2 * math.cos(math.pi / 3), 2 * 0.8660254))
    assert arm_fk([1.0], [0.0]) == pytest.approx((1.0, 0.0))


def test_arm_fk_two_links_course() -> None:
    # x = r1 cos t1 + r2 cos(t1 + t2), y = r1 sin t1 + r2 sin(t1 + t2)
    r1, r2, t1, t2 = 3.0, 2.0, 0.4, -1.1
    x, y = arm_fk([r1, r2], [t1, t2])
    assert x == pytest.approx(r1 * math.cos(t1) + r2 * math.cos(t1 + t2))
    assert y == pytest.approx(r1 * math.sin(t1) + r2 * math.sin(t1 + t2))
    # Folded straight up then right: (0, 3) + (2, 0).
    assert arm_fk([r1, r2], [math.pi / 2, -math.pi / 2]) == pytest.approx((2.0, 3.0))


def test_arm_fk_any_length_and_errors() -> None:
    # Four unit links, each turning a quarter: a closed square back to the origin.
    assert arm_fk([1.0] * 4, [math.pi / 2] * 4) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert arm_fk([], []) == (0.0, 0.0)
    with pytest.raises(ValueError, match="same length"):
        arm_fk([1.0, 2.0], [0.0])
    with pytest.raises(ValueError, match=r"joint_angles\[1\]"):
        arm_fk([1.0, 2.0], [0.0, float("nan")])


def test_arm_ik_one_link_course() -> None:
    # theta1 = atan2(y, x), r = sqrt(x^2 + y^2)
    assert arm_ik_one_link(3.0, 4.0) == pytest.approx((math.atan2(4, 3), 5.0))
    assert arm_ik_one_link(-1.0, 0.0) == pytest.approx((math.pi, 1.0))
    assert arm_ik_one_link(-1.0, -0.0) == (math.pi, 1.0)  # atan2 gives -pi: out of (-pi, pi]
    assert arm_ik_one_link(0.0, 0.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="y"):
        arm_ik_one_link(1.0, float("inf"))


@given(r=st.floats(1e-3, 1e3), theta=st.floats(-math.pi, math.pi))
def test_arm_ik_fk_round_trip(r: float, theta: float) -> None:
    x, y = arm_fk([r], [theta])
    theta2, r2 = arm_ik_one_link(x, y)
    assert r2 == pytest.approx(r, rel=1e-12)
    assert angle_diff(theta2, theta) == pytest.approx(0.0, abs=1e-9)


# --- wrap_angle -------------------------------------------------------------------------------


def test_wrap_angle_ends() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2 * math.pi) == pytest.approx(0.0, abs=1e-15)
    assert wrap_angle(-math.pi / 2) == -math.pi / 2
    assert wrap_angle(7 * math.pi / 2) == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError, match="angle"):
        wrap_angle(float("nan"))


@given(st.floats(-1e9, 1e9, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-6)
    assert wrap_angle(w) == w  # idempotent
