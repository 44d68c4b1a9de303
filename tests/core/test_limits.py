"""Speed limits with ROS 2 diff_drive_controller SpeedLimiter semantics."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core.limits import BodyLimiter, BodyLimiterState, SpeedLimiter

NAN = float("nan")
EPS = 1e-9


# --- parameters -------------------------------------------------------------------------------


def test_unset_means_unlimited() -> None:
    free = SpeedLimiter()
    assert not (free.has_velocity_limits or free.has_acceleration_limits or free.has_jerk_limits)
    assert free.limit(123.0, -50.0, 7.0, 0.01) == 123.0
    nan = SpeedLimiter(max_velocity=NAN, max_acceleration=NAN, max_jerk=NAN)
    assert nan == free  # NaN is normalised to None, as ROS treats .NAN
    # A min_* without its max_* is deactivated with it, as in control_toolbox.
    assert SpeedLimiter(min_velocity=-1.0).limit(-5.0, 0.0, 0.0, 0.1) == -5.0


def test_defaults_mirror_the_maximum() -> None:
    s = SpeedLimiter(max_velocity=1.0, max_acceleration=2.0, max_jerk=3.0).resolved
    assert s.min_velocity == -1.0 and s.min_jerk == -3.0
    assert s.max_acceleration_reverse == -2.0  # -max_acceleration
    assert s.max_deceleration == -2.0  # = max_acceleration_reverse
    assert s.max_deceleration_reverse == 2.0  # = -max_deceleration
    a = SpeedLimiter(max_acceleration=1.0, max_deceleration=-3.0).resolved
    assert a.max_acceleration_reverse == -1.0 and a.max_deceleration_reverse == 3.0


def test_the_fields_keep_what_was_given() -> None:
    """The filled-in limits had been written back into the fields: a dump then carried
    min_acceleration beside the keys it fills, which the limiter refuses (every later live
    change was refused), and a live max_velocity kept the old mirrored min_velocity."""
    older = SpeedLimiter(max_velocity=0.5, max_acceleration=1.0, min_acceleration=-2.0)
    assert older.max_deceleration is None and older.resolved.max_deceleration == -2.0
    again = SpeedLimiter(**dataclasses.asdict(older))
    assert again == older and again.resolved == older.resolved
    # A log of before holds min_acceleration beside what it filled in: it reads back.
    logged = SpeedLimiter(max_velocity=0.5, max_acceleration=1.0, min_acceleration=-2.0,
                          max_deceleration=-2.0, max_acceleration_reverse=-2.0,
                          max_deceleration_reverse=1.0)
    assert logged.resolved == older.resolved
    with pytest.raises(ValueError, match="cannot be combined with max_deceleration"):
        SpeedLimiter(max_acceleration=1.0, min_acceleration=-2.0, max_deceleration=-1.0)
    s = SpeedLimiter(max_velocity=0.5)
    assert s.min_velocity is None and s.resolved.min_velocity == -0.5
    changed = dataclasses.replace(s, max_velocity=0.3)
    assert changed.limit(-1.0, 0.0, 0.0, 0.1) == -0.3


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"max_velocity": -1.0}, "max_velocity"),
        ({"min_velocity": 0.5, "max_velocity": 1.0}, "min_velocity"),
        ({"max_acceleration": -1.0}, "max_acceleration"),
        ({"max_acceleration": 1.0, "max_deceleration": 1.0}, "max_deceleration"),
        ({"max_acceleration": 1.0, "max_acceleration_reverse": 1.0}, "max_acceleration_reverse"),
        ({"max_acceleration": 1.0, "max_deceleration_reverse": -1.0}, "max_deceleration_reverse"),
        ({"max_jerk": -1.0}, "max_jerk"),
        ({"max_jerk": 1.0, "min_jerk": 2.0}, "min_jerk"),
        ({"max_velocity": "fast"}, "max_velocity"),
        ({"max_velocity": True}, "max_velocity"),
        ({"min_acceleration": 1.0}, "min_acceleration"),
        ({"min_acceleration": -1.0, "max_deceleration": -2.0}, "min_acceleration"),
    ],
)
def test_parameter_validation_names_the_field(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        SpeedLimiter(**kwargs)  # type: ignore[arg-type]


# --- the ROS semantics on worked numbers ------------------------------------------------------


def test_velocity_clamp() -> None:
    s = SpeedLimiter(min_velocity=-0.5, max_velocity=1.0)
    assert s.limit(2.0, 0.0, 0.0, 0.1) == 1.0
    assert s.limit(-2.0, 0.0, 0.0, 0.1) == -0.5
    assert s.limit(0.3, 0.0, 0.0, 0.1) == 0.3
    assert s.limit_velocity(9.0) == 1.0


def test_acceleration_forward_and_reverse() -> None:
    s = SpeedLimiter(max_acceleration=1.0, max_deceleration=-3.0)  # per second; dt = 0.1
    assert s.limit(2.0, 0.5, 0.5, 0.1) == pytest.approx(0.6)  # speeding up forward: +0.1
    assert s.limit(0.0, 0.5, 0.5, 0.1) == pytest.approx(0.2)  # braking forward: -0.3
    assert s.limit(-2.0, -0.5, -0.5, 0.1) == pytest.approx(-0.6)  # speeding up backwards
    assert s.limit(0.0, -0.5, -0.5, 0.1) == pytest.approx(-0.2)  # braking backwards: +0.3
    assert s.limit(2.0, 0.0, 0.0, 0.1) == pytest.approx(0.1)  # from rest: max_acceleration
    assert s.limit(-2.0, 0.0, 0.0, 0.1) == pytest.approx(-0.1)  # or max_acceleration_reverse
    assert s.limit_acceleration(2.0, 0.5, 0.1) == pytest.approx(0.6)


def test_older_api_min_acceleration() -> None:
    s = SpeedLimiter(min_acceleration=-2.0, max_acceleration=1.0)
    # Old semantics: dv in [min_acceleration*dt, max_acceleration*dt], whatever the sign of v0.
    assert s.limit(-5.0, 0.5, 0.5, 0.1) == pytest.approx(0.3)
    assert s.limit(-5.0, -0.5, -0.5, 0.1) == pytest.approx(-0.7)
    assert s.limit(5.0, -0.5, -0.5, 0.1) == pytest.approx(-0.4)


def test_jerk_limits_only_a_growing_increment() -> None:
    s = SpeedLimiter(max_jerk=10.0)  # dt = 0.1: the increment may change by 10 * 0.01 = 0.1
    # Previous increment 0.1 (0 -> 0.1); asked 0.4 more: increment may grow to 0.2 only.
    assert s.limit(0.5, 0.1, 0.0, 0.1) == pytest.approx(0.3)
    assert s.limit(-0.5, -0.1, 0.0, 0.1) == pytest.approx(-0.3)
    # Easing off (the increment shrinks): not limited, as control_toolbox since its issue #240.
    assert s.limit(0.25, 0.2, 0.0, 0.1) == 0.25
    assert s.limit(0.2, 0.2, 0.0, 0.1) == 0.2
    assert s.limit_jerk(0.5, 0.1, 0.0, 0.1) == pytest.approx(0.3)


def test_order_is_jerk_then_acceleration_then_velocity() -> None:
    s = SpeedLimiter(max_velocity=0.25, max_acceleration=1.5, max_jerk=10.0)
    # jerk: 0.5 -> 0.3; acceleration: 0.3 - 0.1 = 0.2 > 0.15 -> 0.25; velocity: 0.25.
    assert s.limit(0.5, 0.1, 0.0, 0.1) == pytest.approx(0.25)
    assert s.limit(0.5, 0.1, 0.0, 0.05) == pytest.approx(0.175)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((NAN, 0.0, 0.0, 0.1), "v"),
        ((0.0, math.inf, 0.0, 0.1), "v0"),
        ((0.0, 0.0, -math.inf, 0.1), "v1"),
        ((0.0, 0.0, 0.0, NAN), "dt"),
        ((0.0, 0.0, 0.0, 0.0), "dt"),
        ((0.0, 0.0, 0.0, -0.1), "dt"),
    ],
)
def test_non_finite_inputs_are_rejected(args: tuple[float, float, float, float], name: str) -> None:
    s = SpeedLimiter(max_velocity=1.0, max_acceleration=1.0, max_jerk=1.0)
    with pytest.raises(ValueError, match=rf"^{name} must"):
        s.limit(*args)


# --- properties -------------------------------------------------------------------------------


def _opt(strategy: st.SearchStrategy[float]) -> st.SearchStrategy[float | None]:
    return st.one_of(st.none(), strategy)


nonneg = st.floats(0.0, 10.0)
nonpos = st.floats(-10.0, 0.0)
limiters = st.builds(
    SpeedLimiter,
    min_velocity=_opt(nonpos),
    max_velocity=_opt(nonneg),
    max_acceleration=_opt(nonneg),
    max_deceleration=_opt(nonpos),
    max_acceleration_reverse=_opt(nonpos),
    max_deceleration_reverse=_opt(nonneg),
    min_jerk=_opt(nonpos),
    max_jerk=_opt(nonneg),
)
commands = st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(1e-3, 1.0)), min_size=1, max_size=50)


def _accel_bounds(limiter: SpeedLimiter, v0: float) -> tuple[float, float]:
    s = limiter.resolved
    if s.max_acceleration is None:
        return -math.inf, math.inf
    if v0 > 0:
        low, high = s.max_deceleration, s.max_acceleration
    elif v0 < 0:
        low, high = s.max_acceleration_reverse, s.max_deceleration_reverse
    else:
        low, high = s.max_acceleration_reverse, s.max_acceleration
    assert low is not None and high is not None
    return low, high


@settings(max_examples=200, deadline=None)
@given(s=limiters, seq=commands)
def test_velocity_and_acceleration_limits_are_never_exceeded(
    s: SpeedLimiter, seq: list[tuple[float, float]]
) -> None:
    v0 = v1 = 0.0
    for raw, dt in seq:
        out = s.limit(raw, v0, v1, dt)
        assert math.isfinite(out)
        b = s.resolved
        if b.min_velocity is not None and b.max_velocity is not None:
            assert b.min_velocity - EPS <= out <= b.max_velocity + EPS
        low, high = _accel_bounds(s, v0)
        scale = EPS * (1 + abs(v0))
        assert low * dt - scale <= out - v0 <= high * dt + scale
        v0, v1 = out, v0


@settings(max_examples=200, deadline=None)
@given(
    max_jerk=nonneg,
    min_jerk=_opt(nonpos),
    seq=commands,
)
def test_jerk_limit_holds_whenever_it_applies(
    max_jerk: float, min_jerk: float | None, seq: list[tuple[float, float]]
) -> None:
    s = SpeedLimiter(max_jerk=max_jerk, min_jerk=min_jerk)
    low = s.resolved.min_jerk
    assert low is not None
    v0 = v1 = 0.0
    for raw, dt in seq:
        out = s.limit(raw, v0, v1, dt)
        change = (out - v0) - (v0 - v1)
        scale = EPS * (1 + abs(v0) + abs(v1))
        within = low * dt * dt - scale <= change <= max_jerk * dt * dt + scale
        assert within or out == raw  # limited, or easing off (left alone, as in ROS)
        v0, v1 = out, v0


@given(raw=st.floats(-1e6, 1e6), v0=st.floats(-1e6, 1e6), v1=st.floats(-1e6, 1e6))
def test_unlimited_is_identity(raw: float, v0: float, v1: float) -> None:
    assert SpeedLimiter().limit(raw, v0, v1, 0.1) == raw


# --- both axes --------------------------------------------------------------------------------


def test_body_limiter_composes_linear_and_angular() -> None:
    body = BodyLimiter(
        linear=SpeedLimiter(max_velocity=0.5, max_acceleration=1.0),
        angular=SpeedLimiter(max_velocity=2.0, max_acceleration=4.0),
    )
    state = BodyLimiterState()
    outputs = []
    for _ in range(8):
        state, out = body.step(state, 10.0, -10.0, 0.1)
        outputs.append(out)
    assert outputs[0] == pytest.approx((0.1, -0.4))
    assert outputs[1] == pytest.approx((0.2, -0.8))
    assert outputs[-1] == pytest.approx((0.5, -2.0))  # ramps, then saturates
    assert state.last == outputs[-1] and state.second_to_last == outputs[-2]
    assert body.limit(10.0, -10.0, (0.1, -0.4), (0.0, 0.0), 0.1) == pytest.approx((0.2, -0.8))
    with pytest.raises(ValueError, match="v0"):
        body.limit(1.0, 1.0, (NAN, 0.0), (0.0, 0.0), 0.1)
