"""robotd.core.pid: the course's discrete PID, and the additions around it."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from robotd.core.pid import AntiWindup, DerivativeOn, Pid, PidParams


def course_pid(kp: float, ki: float, kd: float, dt: float, samples: list[tuple[float, float]]):
    """The course's steps 5-8, written out literally (eP[0] = eI[0] = 0)."""
    e_prev, e_int, out = 0.0, 0.0, []
    for setpoint, measured in samples:
        e_p = setpoint - measured
        e_d = e_p - e_prev
        e_int = e_int + e_p
        out.append(kp * e_p + ki * e_int * dt + kd * e_d / dt)
        e_prev = e_p
    return out


SAMPLES = [(10.0, 0.0), (10.0, 3.0), (10.0, 6.5), (10.0, 9.0), (12.0, 10.5), (12.0, 12.5)]


def test_course_formula_by_hand() -> None:
    # Kp=2, Ki=0.5, Kd=0.1, dt=0.1; first step: eP=10, eD=10, eI=10 -> 20 + 0.5 + 10 = 30.5
    pid = Pid(PidParams(kp=2.0, ki=0.5, kd=0.1))
    got = [pid.step(sp, m, 0.1).output for sp, m in SAMPLES]
    assert got[0] == pytest.approx(30.5, rel=1e-12)
    # second step: eP=7, eD=-3, eI=17 -> 14 + 0.85 - 3 = 11.85
    assert got[1] == pytest.approx(11.85, rel=1e-12)
    assert got == pytest.approx(course_pid(2.0, 0.5, 0.1, 0.1, SAMPLES), rel=1e-12)


def test_terms_sum_to_output_and_are_exposed() -> None:
    pid = Pid(PidParams(kp=2.0, ki=0.5, kd=0.1, ff_velocity=0.3, ff_static=1.0))
    r = pid.step(10.0, 4.0, 0.1)
    assert (r.p, r.i, r.d, r.ff, r.error) == pytest.approx((12.0, 0.3, 6.0, 4.0, 6.0))
    assert r.output == pytest.approx(r.p + r.i + r.d + r.ff)
    assert not r.saturated


def test_feedforward_sign_and_zero() -> None:
    pid = Pid(PidParams(ff_static=5.0, ff_velocity=2.0))
    assert pid.step(-3.0, -3.0, 0.1).ff == pytest.approx(-11.0)
    assert pid.step(0.0, 0.0, 0.1).ff == 0.0
    assert pid.step(1.0, 1.0, 0.1).output == pytest.approx(7.0)


def test_limits_and_saturated_flag() -> None:
    pid = Pid(PidParams(kp=100.0, output_min=-255, output_max=255))
    r = pid.step(10.0, 0.0, 0.1)
    assert (r.output, r.saturated, r.p) == (255, True, 1000.0)
    assert pid.step(-10.0, 0.0, 0.1).output == -255


def test_reset_forgets_integral_and_history() -> None:
    pid = Pid(PidParams(kp=1.0, ki=1.0, kd=1.0))
    first = pid.step(1.0, 0.0, 0.1)
    pid.step(1.0, 0.5, 0.1)
    pid.reset()
    assert pid.step(1.0, 0.0, 0.1) == first


# --- anti-windup -------------------------------------------------------------------------------


def ticks_to_recover(mode: AntiWindup, windup_ticks: int) -> int:
    """First-order plant (tau 0.5 s, gain 1) behind a +-1 actuator limit, T = 0.1 s.

    The setpoint 2.0 is unreachable for ``windup_ticks`` (the integrator winds up), then drops
    to 0.5; return the ticks until y stays within 2 % of 0.5.
    """
    dt, tau = 0.1, 0.5
    pid = Pid(PidParams(kp=1.0, ki=2.0, output_min=-1.0, output_max=1.0, anti_windup=mode))
    a = math.exp(-dt / tau)
    y = 0.0
    for _ in range(windup_ticks):
        u = pid.step(2.0, y, dt).output
        y = a * y + (1 - a) * u
    trace = []
    for _ in range(400):
        u = pid.step(0.5, y, dt).output
        y = a * y + (1 - a) * u
        trace.append(abs(y - 0.5) <= 0.01)
    assert trace[-1], "did not settle at all"
    last_out = max(i for i, ok in enumerate(trace) if not ok)
    return last_out + 1


@pytest.mark.parametrize("windup_ticks", [20, 50, 100])
@pytest.mark.parametrize("mode", [AntiWindup.CLAMPING, AntiWindup.BACK_CALCULATION])
def test_anti_windup_recovers_faster(mode: AntiWindup, windup_ticks: int) -> None:
    without = ticks_to_recover(AntiWindup.NONE, windup_ticks)
    with_aw = ticks_to_recover(mode, windup_ticks)
    assert with_aw < without / 2
    # without anti-windup, the longer the windup the longer the recovery; with it, not
    assert with_aw == ticks_to_recover(mode, 10 * windup_ticks)


def test_windup_grows_without_anti_windup() -> None:
    assert ticks_to_recover(AntiWindup.NONE, 100) > ticks_to_recover(AntiWindup.NONE, 20)


def test_clamping_keeps_integral_while_pushing_into_limit() -> None:
    pid = Pid(PidParams(kp=1.0, ki=1.0, output_max=1.0, anti_windup=AntiWindup.CLAMPING))
    for _ in range(50):
        pid.step(5.0, 0.0, 0.1)
    # the first step's increment already saturated the output: it was dropped, and so on
    assert pid.state.integral == 0.0


def test_back_calculation_tracking_time() -> None:
    pr = PidParams(
        kp=1.0, ki=1.0, output_max=1.0, anti_windup="back_calculation", tracking_time=0.2
    )
    pid = Pid(pr)
    r = pid.step(5.0, 0.0, 0.1)  # unsat = 5 + 0.5 -> integral 0.5 + (0.1/0.2)*(1 - 5.5)
    assert r.output == 1.0 and r.i == pytest.approx(0.5)
    assert pid.state.integral == pytest.approx(0.5 - 0.5 * 4.5)


# --- bumpless gain changes ---------------------------------------------------------------------


def test_changing_ki_does_not_jump_output() -> None:
    pid = Pid(PidParams(kp=2.0, ki=1.0))
    for m in (0.0, 0.3, 0.6, 0.8):
        pid.step(1.0, m, 0.1)
    before = pid.step(1.0, 1.0, 0.1)  # error 0: output is the integral alone
    pid.set_params(PidParams(kp=2.0, ki=10.0))
    after = pid.step(1.0, 1.0, 0.1)
    assert after.output == before.output
    # the course's form Ki*eI*dt would have multiplied the I term by 10
    assert before.i * 10 != pytest.approx(after.output)


def test_changing_kp_is_bumpless_when_integrating() -> None:
    ref, changed = Pid(PidParams(kp=2.0, ki=1.0)), Pid(PidParams(kp=2.0, ki=1.0))
    for m in (0.0, 0.3, 0.5):
        ref.step(1.0, m, 0.1)
        changed.step(1.0, m, 0.1)
    changed.set_params(PidParams(kp=5.0, ki=1.0))
    assert changed.step(1.0, 0.5, 0.1).output == pytest.approx(ref.step(1.0, 0.5, 0.1).output)


# --- derivative --------------------------------------------------------------------------------


def test_derivative_on_measurement_has_no_setpoint_kick() -> None:
    on_error = Pid(PidParams(kd=1.0))
    on_meas = Pid(PidParams(kd=1.0, derivative_on=DerivativeOn.MEASUREMENT))
    for pid in (on_error, on_meas):
        pid.step(0.0, 0.0, 0.1)
    assert on_error.step(5.0, 0.0, 0.1).d == pytest.approx(50.0)
    assert on_meas.step(5.0, 0.0, 0.1).d == 0.0
    # but it still acts on the plant's motion, with the sign of -d(measured)/dt
    assert on_meas.step(5.0, 1.0, 0.1).d == pytest.approx(-10.0)


@pytest.mark.parametrize("filt", [{"derivative_filter_tau": 0.3}, {"derivative_filter_n": 2.0}])
def test_derivative_filter_attenuates_noise(filt: dict[str, float]) -> None:
    rng = random.Random(7)
    noise = [rng.gauss(0.0, 0.1) for _ in range(500)]
    base = {"kp": 1.0, "kd": 0.5, "derivative_on": "measurement"}

    def d_std(params: PidParams) -> float:
        pid = Pid(params)
        ds = [pid.step(1.0, 1.0 + n, 0.1).d for n in noise]
        mean = sum(ds) / len(ds)
        return math.sqrt(sum((x - mean) ** 2 for x in ds) / len(ds))

    raw, filtered = d_std(PidParams(**base)), d_std(PidParams(**base, **filt))
    assert filtered < raw / 3


def test_the_filter_attenuates_a_starts_kick_too() -> None:
    """Seeded with the first raw derivative, the filter passed the kick of a start from rest
    (derivative on error) whole, then held it: D 100, 90.9, 82.6, ... at tau 1 s."""
    pid = Pid(PidParams(kp=1.0, kd=1.0, derivative_filter_tau=1.0))
    ds = [pid.step(1.0, 0.0, 0.01).d for _ in range(200)]
    raw_kick = 1.0 * 1.0 / 0.01
    assert ds[0] == pytest.approx(raw_kick * 0.01 / 1.01)  # filtered from 0, as at rest
    assert sum(d * 0.01 for d in ds) <= raw_kick * 0.01  # no more than the unfiltered kick


def test_filter_n_gives_tau() -> None:
    assert PidParams(kp=2.0, kd=0.4, derivative_filter_n=10).filter_tau == pytest.approx(0.02)


# --- properties --------------------------------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False)
gain = st.floats(0, 1e3, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    kp=gain,
    ki=gain,
    kd=gain,
    mode=st.sampled_from(list(AntiWindup)),
    don=st.sampled_from(list(DerivativeOn)),
    tau=st.floats(0, 1),
    limit=st.floats(1e-3, 1e4),
    steps=st.lists(st.tuples(finite, finite, st.floats(1e-3, 10)), min_size=1, max_size=30),
)
def test_output_within_limits_and_finite(kp, ki, kd, mode, don, tau, limit, steps) -> None:
    pid = Pid(
        PidParams(
            kp=kp,
            ki=ki,
            kd=kd,
            output_min=-limit,
            output_max=limit,
            anti_windup=mode,
            derivative_on=don,
            derivative_filter_tau=tau,
        )
    )
    for sp, m, dt in steps:
        r = pid.step(sp, m, dt)
        assert -limit <= r.output <= limit
        assert all(math.isfinite(x) for x in (r.output, r.p, r.i, r.d, r.ff))


@settings(max_examples=50, deadline=None)
@given(steps=st.lists(st.tuples(finite, finite), min_size=1, max_size=20))
def test_deterministic(steps) -> None:
    a, b = (Pid(PidParams(kp=1.5, ki=0.3, kd=0.01, output_min=-9, output_max=9)) for _ in "ab")
    assert [a.step(s, m, 0.1) for s, m in steps] == [b.step(s, m, 0.1) for s, m in steps]


# --- bad inputs --------------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_bad_dt_named(dt: float) -> None:
    pid = Pid(PidParams(kp=1.0, ki=1.0))
    with pytest.raises(ValueError, match="dt"):
        pid.step(1.0, 0.0, dt)
    assert pid.state.integral == 0.0


@pytest.mark.parametrize("arg", ["setpoint", "measured"])
def test_non_finite_input_named(arg: str) -> None:
    kwargs = {"setpoint": 1.0, "measured": 0.0, "dt": 0.1, arg: math.nan}
    with pytest.raises(ValueError, match=arg):
        Pid(PidParams(kp=1.0)).step(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kp": math.nan}, "kp"),
        ({"ki": math.inf}, "ki"),
        ({"tracking_time": 0.0}, "tracking_time"),
        ({"derivative_filter_tau": -1.0}, "derivative_filter_tau"),
        ({"output_min": 5.0, "output_max": 1.0}, "output_min"),
        ({"derivative_filter_n": 5.0}, "derivative_filter_n"),
        ({"kp": 1.0, "derivative_filter_n": 5.0, "derivative_filter_tau": 0.1}, "not both"),
        ({"anti_windup": "sometimes"}, "anti_windup"),
        ({"kpp": 1.0}, "kpp"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        PidParams(**kwargs)
