"""robotd.core.tuning: the course's Ziegler-Nichols table, relay feedback, step metrics."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core.pid import Pid, PidParams
from robotd.core.tuning import (
    PTrial,
    ZieglerNicholsGains,
    relay_analysis,
    relay_feedback,
    step_metrics,
    tyreus_luyben,
    ultimate_gain,
    ziegler_nichols,
)


def lag_chain(n: int, tau: float = 1.0) -> Callable[[float, float], float]:
    """Plant 1/(tau*s + 1)^n, RK4 with the input held over the step; step(u, dt) -> y."""
    x = [0.0] * n

    def f(state: list[float], u: float) -> list[float]:
        prev, out = u, []
        for xi in state:
            out.append((prev - xi) / tau)
            prev = xi
        return out

    def step(u: float, dt: float) -> float:
        nonlocal x
        k1 = f(x, u)
        k2 = f([a + dt / 2 * b for a, b in zip(x, k1, strict=True)], u)
        k3 = f([a + dt / 2 * b for a, b in zip(x, k2, strict=True)], u)
        k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], u)
        x = [
            a + dt / 6 * (b + 2 * c + 2 * d + e)
            for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
        ]
        return x[-1]

    return step


# --- Ziegler-Nichols: the course's table -------------------------------------------------------


def test_ziegler_nichols_course_table() -> None:
    # Kcr = 10, Pcr = 2 s
    p = ziegler_nichols(10.0, 2.0, "P")
    assert (p.kp, p.ti, p.td) == (5.0, math.inf, 0.0)
    pi = ziegler_nichols(10.0, 2.0, "PI")
    assert (pi.kp, pi.ti, pi.td) == pytest.approx((4.5, 2.0 / 1.2, 0.0))
    pid = ziegler_nichols(10.0, 2.0)
    assert (pid.kp, pid.ti, pid.td) == pytest.approx((6.0, 1.0, 0.25))
    assert isinstance(pid, ZieglerNicholsGains)


def test_parallel_gains() -> None:
    assert ziegler_nichols(10.0, 2.0).parallel() == pytest.approx((6.0, 6.0, 1.5))
    assert ziegler_nichols(10.0, 2.0, "P").parallel() == (5.0, 0.0, 0.0)
    assert ziegler_nichols(10.0, 2.0, "PI").parallel() == pytest.approx((4.5, 2.7, 0.0))


def test_tyreus_luyben() -> None:
    g = tyreus_luyben(8.0, 3.0, "PI")
    assert (g.kp, g.ti, g.td) == pytest.approx((2.5, 6.6, 0.0))
    g = tyreus_luyben(8.0, 3.0, "PID")
    assert (g.kp, g.ti, g.td) == pytest.approx((8 / 2.2, 6.6, 3 / 6.3))


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((10.0, 2.0, "PD"), "controller"),
        ((0.0, 2.0, "PID"), "k_cr"),
        ((-1.0, 2.0, "PID"), "k_cr"),
        ((10.0, math.nan, "PID"), "p_cr"),
        ((10.0, math.inf, "PID"), "p_cr"),
    ],
)
def test_ziegler_nichols_bad_inputs(args: tuple[float, float, str], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ziegler_nichols(*args)


def test_tyreus_luyben_has_no_p_rule() -> None:
    with pytest.raises(ValueError, match="controller"):
        tyreus_luyben(8.0, 3.0, "P")


# --- relay feedback ----------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    amp=st.floats(0.05, 50),
    period=st.floats(0.2, 20),
    offset=st.floats(-100, 100),
    d=st.floats(0.1, 100),
)
def test_relay_analysis_on_synthetic_sinusoid(amp, period, offset, d) -> None:
    t = np.linspace(0.0, 8 * period, 4001)
    y = offset + amp * np.sin(2 * np.pi * t / period + 0.3)
    r = relay_analysis(t, y, d)
    assert r.pu == pytest.approx(period, rel=1e-3)
    assert r.amplitude == pytest.approx(amp, rel=1e-3)
    assert r.ku == pytest.approx(4 * d / (math.pi * amp), rel=1e-3)
    assert r.cycles == 4


def test_relay_analysis_uses_last_cycles_after_transient() -> None:
    t = np.linspace(0.0, 30.0, 6001)
    transient = 5.0 * np.exp(-t)  # a decaying start offsets the early cycles
    y = transient + 0.5 * np.sin(2 * np.pi * t / 2.5)
    r = relay_analysis(t, y, 1.0, cycles=3)
    assert (r.cycles, r.pu, r.amplitude) == (3, pytest.approx(2.5, rel=1e-3), pytest.approx(0.5))


def run_relay(plant: Callable[[float, float], float], hysteresis: float, seconds: float):
    dt, y, u, ts, ys = 0.005, 0.0, 0.0, [], []
    for k in range(int(seconds / dt)):
        u = relay_feedback(1.0 - y, u, amplitude=1.0, hysteresis=hysteresis, bias=1.0)
        y = plant(u, dt)
        ts.append((k + 1) * dt)
        ys.append(y)
    return ts, ys


def test_relay_on_third_order_plant_matches_critical_point() -> None:
    # 1/(s+1)^3: phase -180 deg at w = sqrt(3); Ku = (1 + 3)^(3/2) = 8, Pu = 2 pi/sqrt(3)
    ts, ys = run_relay(lag_chain(3), 0.0, 40.0)
    r = relay_analysis(ts, ys, 1.0)
    assert r.ku == pytest.approx(8.0, rel=0.05)  # describing-function approximation: ~3 %
    assert r.pu == pytest.approx(2 * math.pi / math.sqrt(3), rel=0.03)
    assert r.period_spread < 0.01 and r.amplitude_spread < 0.01
    zn = r.ziegler_nichols()
    assert zn.kp == pytest.approx(0.6 * r.ku)
    assert r.tyreus_luyben("PI").kp == pytest.approx(r.ku / 3.2)


def test_relay_with_hysteresis_finds_the_shifted_point() -> None:
    # With hysteresis eps the loop oscillates where G(jw) = -1/N(a), N the relay's describing
    # function: |G| = pi*a/(4d), phase = -180 deg + asin(eps/a) (the relay itself lags, so the
    # plant needs less): a lower frequency, a larger amplitude, a lower Ku.
    eps = 0.02
    r = relay_analysis(*run_relay(lag_chain(3), eps, 40.0), 1.0, hysteresis=eps)
    w = 2 * math.pi / r.pu
    assert (1 + w * w) ** -1.5 == pytest.approx(math.pi * r.amplitude / 4, rel=0.05)
    phase = -3 * math.atan(w)
    assert math.degrees(phase) == pytest.approx(
        -180 + math.degrees(math.asin(eps / r.amplitude)), abs=2.0
    )
    assert r.pu > 2 * math.pi / math.sqrt(3) and r.ku < 8.0


def test_relay_on_first_order_plus_dead_time() -> None:
    tau, dead = 1.0, 0.5
    # critical frequency: w*L + atan(w*tau) = pi, by bisection
    lo, hi = 0.01, 20.0
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if mid * dead + math.atan(mid * tau) < math.pi else (lo, mid)
    w180 = lo
    ku_true, pu_true = math.hypot(1.0, w180 * tau), 2 * math.pi / w180
    dt = 0.005
    a = math.exp(-dt / tau)
    delay = [0.0] * round(dead / dt)
    y = u = 0.0
    ts, ys = [], []
    for k in range(int(30 / dt)):
        u = relay_feedback(-y, u, amplitude=1.0) if k else 1.0
        delay.append(u)
        y = a * y + (1 - a) * delay.pop(0)
        ts.append(k * dt)
        ys.append(y)
    r = relay_analysis(ts, ys, 1.0)
    # the relay's square wave is poorly filtered by one lag: the describing function
    # underestimates Ku by ~15 % here (a known limit of the method), Pu is close
    assert r.ku == pytest.approx(ku_true, rel=0.2) and r.ku < ku_true
    assert r.pu == pytest.approx(pu_true, rel=0.05)


def test_relay_analysis_errors() -> None:
    t = np.linspace(0, 10, 1001)
    with pytest.raises(ValueError, match="constant"):
        relay_analysis(t, np.ones_like(t), 1.0)
    with pytest.raises(ValueError, match="too few"):
        relay_analysis(t, np.sin(2 * np.pi * t / 8.0), 1.0)  # barely one cycle
    with pytest.raises(ValueError, match="d must be"):
        relay_analysis(t, np.sin(t), 0.0)
    with pytest.raises(ValueError, match="hysteresis"):
        relay_analysis(t, np.sin(t), 1.0, hysteresis=-1.0)
    with pytest.raises(ValueError, match="equal length"):
        relay_analysis(t, np.sin(t)[:-1], 1.0)
    with pytest.raises(ValueError, match="increasing"):
        relay_analysis(t[::-1], np.sin(t), 1.0)
    with pytest.raises(ValueError, match="finite"):
        relay_analysis(t, np.where(t > 5, np.nan, np.sin(t)), 1.0)
    with pytest.raises(ValueError, match="hysteresis"):
        relay_analysis(t, 0.01 * np.sin(5 * t), 1.0, hysteresis=0.5)


def test_relay_feedback_hysteresis() -> None:
    assert relay_feedback(0.2, 0.0, 3.0, hysteresis=0.1, bias=1.0) == 4.0
    assert relay_feedback(-0.2, 4.0, 3.0, hysteresis=0.1, bias=1.0) == -2.0
    assert relay_feedback(0.05, -2.0, 3.0, hysteresis=0.1, bias=1.0) == -2.0  # holds


# --- the course's manual experiment: raise Kp until sustained oscillation ----------------------


def p_only_trial(kp: float) -> PTrial:
    plant, dt, y, ts, ys = lag_chain(3), 0.01, 0.0, [], []
    for k in range(4000):
        y = plant(kp * (1.0 - y), dt)
        ts.append(k * dt)
        ys.append(y)
    return PTrial(kp, ts, ys)


def test_ultimate_gain_from_p_only_trials() -> None:
    result = ultimate_gain([p_only_trial(kp) for kp in (4.0, 6.0, 7.5, 8.5, 10.0)])
    assert result.k_cr == pytest.approx(8.0, rel=0.03)
    assert result.p_cr == pytest.approx(2 * math.pi / math.sqrt(3), rel=0.03)
    assert list(result.ratios) == sorted(result.ratios)  # more gain, less damping
    assert result.ratios[0] < 0.5 < 1.0 < result.ratios[-1]
    gains = ziegler_nichols(result.k_cr, result.p_cr)
    assert gains.kp == pytest.approx(4.8, rel=0.03)


def test_ultimate_gain_errors() -> None:
    with pytest.raises(ValueError, match="no sustained oscillation"):
        ultimate_gain([p_only_trial(2.0), p_only_trial(4.0)])
    with pytest.raises(ValueError, match="lowest Kp"):
        ultimate_gain([p_only_trial(10.0)])
    with pytest.raises(ValueError, match="empty"):
        ultimate_gain([])
    with pytest.raises(ValueError, match="kp"):
        ultimate_gain([PTrial(-1.0, [0, 1, 2], [0, 1, 0])])


# --- step metrics ------------------------------------------------------------------------------


def test_step_metrics_first_order() -> None:
    tau = 0.5
    t = np.linspace(0, 5, 50001)
    m = step_metrics(t, 2.0 * (1 - np.exp(-t / tau)), setpoint=2.0)
    assert m.rise_time == pytest.approx(tau * math.log(9), rel=1e-3)
    assert m.overshoot == 0.0
    assert m.settling_time == pytest.approx(tau * math.log(50), rel=1e-3)
    m5 = step_metrics(t, 2.0 * (1 - np.exp(-t / tau)), setpoint=2.0, settling_band=0.05)
    assert m5.settling_time == pytest.approx(tau * math.log(20), rel=1e-3)
    assert m.steady_state_error == pytest.approx(2.0 * math.exp(-10), abs=1e-6)


def test_step_metrics_second_order_overshoot_and_downward_step() -> None:
    zeta, wn = 0.5, 2.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.linspace(0, 15, 30001)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    expected = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))  # 16.3 %
    up = step_metrics(t, y, 1.0)
    assert up.overshoot == pytest.approx(expected, rel=1e-3)
    assert up.peak_time == pytest.approx(math.pi / wd, abs=1e-3)
    down = step_metrics(t, 5.0 - 3.0 * y, setpoint=2.0, initial=5.0)  # 5 -> 2
    assert down.overshoot == pytest.approx(expected, rel=1e-3)
    assert down.rise_time == pytest.approx(up.rise_time)
    assert down.settling_time == pytest.approx(up.settling_time)


def test_step_metrics_not_reached() -> None:
    t = np.linspace(0, 1, 11)
    m = step_metrics(t, 0.5 * t, setpoint=1.0, reference="setpoint")
    assert (m.rise_time, m.settling_time, m.overshoot) == (None, None, 0.0)
    assert m.steady_state_error == pytest.approx(0.5)


def test_step_metrics_errors() -> None:
    with pytest.raises(ValueError, match="no step"):
        step_metrics([0, 1], [0, 1], setpoint=0.0)
    with pytest.raises(ValueError, match="settling_band"):
        step_metrics([0, 1], [0, 1], setpoint=1.0, settling_band=2.0)
    with pytest.raises(ValueError, match="finite"):
        step_metrics([0, 1], [0, 1], setpoint=math.nan)
    with pytest.raises(ValueError, match="no step response"):
        step_metrics([0, 1, 2], [0, 1, 0], setpoint=1.0)
    with pytest.raises(ValueError, match="no step response"):
        step_metrics([0, 1, 2], [0, -1, -1], setpoint=1.0)


def closed_loop_step(params: PidParams, seconds: float = 20.0) -> tuple[list[float], list[float]]:
    """PID at 10 ms on 1/(s+1)^2, unit setpoint step."""
    plant, pid, y, ts, ys, dt = lag_chain(2), Pid(params), 0.0, [], [], 0.01
    for k in range(int(seconds / dt)):
        y = plant(pid.step(1.0, y, dt).output, dt)
        ts.append((k + 1) * dt)
        ys.append(y)
    return ts, ys


def test_course_table_of_gain_effects() -> None:
    def metrics(**gains: float):
        return step_metrics(*closed_loop_step(PidParams(**gains)), setpoint=1.0)

    low, high = metrics(kp=2.0), metrics(kp=8.0)
    # Kp: rise time decreases, overshoot increases, settling time small change (3.40 -> 3.71 s),
    # steady-state error decreases
    assert high.rise_time < low.rise_time
    assert high.overshoot > low.overshoot
    assert high.settling_time == pytest.approx(low.settling_time, rel=0.2)
    assert high.steady_state_error < low.steady_state_error
    assert low.steady_state_error == pytest.approx(1 / 3, rel=1e-3)  # P-only: 1/(1 + Kp)
    # Ki: rise time decreases, overshoot and settling time increase, SS error eliminated
    ki_low, ki_high = metrics(kp=2.0, ki=1.0), metrics(kp=2.0, ki=2.0)
    assert ki_high.rise_time < ki_low.rise_time
    assert ki_high.overshoot > ki_low.overshoot
    assert ki_high.settling_time > ki_low.settling_time
    assert abs(ki_high.steady_state_error) < 1e-3
    # Kd, the course's D on the error (eD = eP(i+1) - eP(i)): rise time small change (0.45 ->
    # 0.48 s), overshoot and settling time decrease (33.8 -> 18.3 %, 3.71 -> 2.58 s),
    # steady-state error small change (none: D is 0 at steady state)
    with_d = metrics(kp=8.0, kd=1.0)
    assert with_d.rise_time == pytest.approx(high.rise_time, rel=0.2)
    assert with_d.overshoot < high.overshoot
    assert with_d.settling_time < high.settling_time
    assert with_d.steady_state_error == pytest.approx(high.steady_state_error, abs=1e-3)


def test_a_step_still_swinging_has_not_settled() -> None:
    """Its last sample in the band had made it "settled" at the trace's end: a wheel swinging
    4.7-11.9 rad/s about 8 was reported settled at 2.0 s."""
    t = np.arange(0, 2.1, 0.1)
    swinging = 8.0 + 3.6 * np.cos(np.pi * t / 0.2)  # a cycle of 0.4 s, 4 ticks
    swinging[0], swinging[-1] = 0.0, 8.1  # from rest; the last sample happens to be in band
    m = step_metrics(t, swinging, setpoint=8.0, reference="setpoint")
    assert m.settling_time is None
    steady = np.where(t < 0.5, swinging, 8.0)  # settled for the last 16 samples: it counts
    assert step_metrics(t, steady, setpoint=8.0, reference="setpoint").settling_time == \
        pytest.approx(0.5)
