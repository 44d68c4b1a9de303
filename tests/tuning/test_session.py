"""From traces to gains, on the simulated base: relay vs the course's ultimate experiment."""

from __future__ import annotations

import math
from functools import cache

import pytest

from robotd.core.controller import Tune
from robotd.core.params import ControllerParams
from robotd.core.tuning import ParallelGains
from robotd.sim import plant
from robotd.tuning_model import fit_wheel_model
from robotd.tuning_session import (
    RelayTuning,
    UltimateTuning,
    config_change,
    relay_result,
    step_result,
    ultimate_result,
    ultimate_search,
    with_gains,
)
from robotd.tuning_sim import simulate
from robotd.tuning_trace import Trace, trace_from_wheels

MOTOR = plant.MotorParams()
TARGET = 8.0


@cache
def relay_tuning(hysteresis: float = 0.3) -> RelayTuning:
    tune = Tune("left", "relay", TARGET, 60.0, 8.0, 0.0, hysteresis=hysteresis)
    return relay_result(simulate(tune).trace)


def ultimate_trial(kp: float) -> Trace:
    return simulate(Tune("left", "ultimate", TARGET, 255.0, 4.0, 0.0, kp=kp)).trace


@cache
def ultimate_tuning() -> UltimateTuning:
    # the course: Ti = inf, Td = 0, raise Kp until the oscillation is sustained
    result, _ = ultimate_search(ultimate_trial, kp_start=10.0, factor=1.1)
    return result


def test_sampled_loop_critical_point_by_hand() -> None:
    # the plant sampled at T = 0.1 s, speed averaged over the period (see WheelModel):
    # z^2 + (kp*b0 - a) z + kp*b1 = 0 has |z| = 1 when kp*b1 = 1
    a = math.exp(-0.1 / MOTOR.time_constant)
    c = MOTOR.time_constant / 0.1 * (1 - a)
    b1 = MOTOR.gain * (c * (1 - a) - a * (1 - c))
    k_u = 1 / b1
    b0 = MOTOR.gain * (1 - c)
    p_u = 2 * math.pi / math.acos(-(k_u * b0 - a) / 2) * 0.1
    assert (round(k_u, 1), round(p_u, 3)) == (37.5, 0.271)
    model = relay_tuning().model
    assert model is not None
    assert model.k_u == pytest.approx(k_u, rel=0.02)
    assert model.p_u == pytest.approx(p_u, rel=0.02)


def test_relay_identifies_the_motor() -> None:
    model = relay_tuning().model
    assert model is not None
    assert model.gain == pytest.approx(MOTOR.gain, rel=0.03)
    assert model.time_constant == pytest.approx(MOTOR.time_constant, rel=0.05)
    assert model.deadband == pytest.approx(MOTOR.deadband, abs=2.0)
    assert model.rms < 0.1  # about the encoder's quantisation, 2 pi/(374 * 0.1) / sqrt(6)


def test_relay_finds_ku_pu_within_15_percent_of_the_ultimate_experiment() -> None:
    relay, ultimate = relay_tuning(), ultimate_tuning()
    assert relay.basis == "model"
    assert relay.k_u == pytest.approx(ultimate.k_cr, rel=0.15)
    assert relay.p_u == pytest.approx(ultimate.p_cr, rel=0.15)
    # the last trial is the sustained one, the ones before it decay
    assert ultimate.trials[-1][1] >= 1.0 > ultimate.trials[-2][1]


def test_describing_function_alone_misses_on_a_10_hz_loop() -> None:
    # the relay switches only on ticks: its limit cycle is 2 ticks (no hysteresis) or 4,
    # never the 2.7 ticks of the critical period; what the classical formula gives
    plain = relay_tuning(0.0).relay
    assert plain.pu == pytest.approx(0.2, abs=0.005)
    assert plain.ku > 2 * ultimate_tuning().k_cr
    wide = relay_tuning(0.3).relay
    assert wide.pu == pytest.approx(0.4, abs=0.005)
    # the model fit from either trace agrees
    m0, m3 = relay_tuning(0.0).model, relay_tuning(0.3).model
    assert m0 is not None and m3 is not None
    assert m0.k_u == pytest.approx(m3.k_u, rel=0.05)


def test_gains_follow_the_rules() -> None:
    r = relay_tuning()
    zn, tl = r.gains["zn"].standard, r.gains["tyreus-luyben"].standard
    assert (zn.kp, zn.ti) == pytest.approx((0.45 * r.k_u, r.p_u / 1.2))
    assert (tl.kp, tl.ti) == pytest.approx((r.k_u / 3.2, 2.2 * r.p_u))
    assert r.gains["zn"].parallel.ki == pytest.approx(zn.kp / zn.ti)
    d = r.as_dict()
    assert d["gains"]["zn"]["kd"] == 0.0 and d["basis"] == "model"


def step_with(gains: ParallelGains | None) -> dict[str, float | None]:
    params = ControllerParams()
    if gains is not None:
        params = with_gains(params, "left", gains)
    sim = simulate(Tune("left", "step", TARGET, 255.0, 3.0, 0.0), params)
    return step_result(sim.trace).as_dict()


def test_gentler_rule_overshoots_less_than_ziegler_nichols() -> None:
    r = relay_tuning()
    zn = step_with(r.gains["zn"].parallel)
    tl = step_with(r.gains["tyreus-luyben"].parallel)
    assert tl["overshoot_pct"] < zn["overshoot_pct"]
    # both reach the target: the integral removes the steady-state error
    for m in (zn, tl):
        assert abs(m["steady_state_error"]) < 0.1
    # the course's ZN gains from its own experiment overshoot about as much
    course = step_with(ultimate_tuning().gains["zn"].parallel)
    assert course["overshoot_pct"] > tl["overshoot_pct"]


def test_step_metrics_in_seconds_and_ticks() -> None:
    m = step_with(None)
    assert m["rise_time_s"] is not None and m["rise_time_ticks"] == pytest.approx(
        m["rise_time_s"] / 0.1
    )
    assert m["settling_time_ticks"] == pytest.approx(m["settling_time_s"] / 0.1)
    assert m["overshoot_pct"] > 0 and abs(m["steady_state_error"]) < 0.1


def test_trace_from_wheels_messages() -> None:
    tune = Tune("right", "step", 5.0, 255.0, 1.0, 0.0)
    msgs = [
        {
            "stamp": 100.0 + 0.1 * k,
            "tick": k,
            "left": {"pwm": 0},
            "right": {"target": 5.0, "measured": 0.5 * k, "pwm": 80, "counts": k},
        }
        for k in range(6)
    ]
    msgs.insert(3, dict(msgs[2]))  # a duplicate is dropped
    msgs.append({"stamp": 200.0, "left": "garbage"})  # no right wheel: skipped
    trace = trace_from_wheels(tune, msgs, 0.1, "tune_done")
    assert [s.t for s in trace.samples] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert [s.measured for s in trace.samples] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    with_elapsed = [
        {**m, "tune": {"elapsed": 0.05 * i, "phase": "step"}} for i, m in enumerate(msgs[:3])
    ]
    t2 = trace_from_wheels(tune, with_elapsed, 0.1)
    assert [s.t for s in t2.samples] == [0.0, 0.05, 0.1] and t2.samples[0].phase == "step"


def test_wrong_or_short_traces_are_refused_clearly() -> None:
    relay = Tune("left", "relay", 8.0, 60.0, 1.0, 0.0)
    empty = Trace(relay, (), 0.1, "tune_aborted: relay left: stopped")
    with pytest.raises(ValueError, match=r"relay trace has 0 samples.*stopped"):
        relay_result(empty)
    with pytest.raises(ValueError, match="expected a trace of a 'step' experiment"):
        step_result(empty)
    with pytest.raises(ValueError, match="no ultimate trials"):
        ultimate_result([])
    with pytest.raises(ValueError, match="kp_start"):
        ultimate_search(ultimate_trial, kp_start=0.0)
    with pytest.raises(ValueError, match="too short"):
        fit_wheel_model(empty)


def test_ultimate_search_gives_up_at_kp_max() -> None:
    with pytest.raises(ValueError, match="kp_max=20"):
        ultimate_search(ultimate_trial, kp_start=10.0, factor=1.5, kp_max=20.0)


def test_config_change_payload() -> None:
    assert config_change("right", ParallelGains(1.0, 2.0, 0.0)) == {
        "controller": {"pid_right": {"kp": 1.0, "ki": 2.0, "kd": 0.0}}
    }


def test_constant_pwm_cannot_be_fitted() -> None:
    from robotd.tuning_trace import Sample

    tune = Tune("left", "relay", 8.0, 60.0, 2.0, 0.0)
    flat = Trace(tune, tuple(Sample(0.1 * k, 8.0, 7.0, 100) for k in range(20)), 0.1)
    with pytest.raises(ValueError, match="PWM never changed"):
        fit_wheel_model(flat)
    with pytest.raises(ValueError, match="no oscillation"):
        relay_result(flat)


def test_a_relay_trace_is_not_an_ultimate_trial() -> None:
    trace = simulate(Tune("left", "relay", 8.0, 60.0, 1.0, 0.0)).trace
    with pytest.raises(ValueError, match="of a 'ultimate' experiment, got 'relay'"):
        ultimate_result([trace])


def test_a_fit_that_is_no_first_order_response_is_refused() -> None:
    """A wheel creeping up for ever had fitted tau = 5 s (the end of the search) and k_u = 1963;
    noise had fitted rms 2.96 rad/s of 3 reached, k_u = 12552. Refused, the relay falls back to
    its describing function, and no reference_tau is applied."""
    from robotd.tuning_trace import Sample

    tune = Tune("left", "step", 8.0, 120.0, 3.0, 0.0)
    pwm = [0 if k < 2 else 120 for k in range(40)]
    creep = Trace(tune, tuple(Sample(0.1 * k, 8.0, 0.05 * k, pwm[k]) for k in range(40)), 0.1)
    with pytest.raises(ValueError, match="ran to the edge of its search"):
        fit_wheel_model(creep)
    noise = Trace(tune, tuple(Sample(0.1 * k, 8.0, (3.0 if k % 2 else -3.0) if k >= 2 else 0.0,
                                    pwm[k]) for k in range(40)), 0.1)
    with pytest.raises(ValueError, match=r"misses the measured speed by .* rms"):
        fit_wheel_model(noise)
    good = simulate(Tune("left", "step", 8.0, 120.0, 3.0, 0.0)).trace
    assert 0.02 < fit_wheel_model(good).time_constant < 5.0


@pytest.mark.parametrize("time_constant", [0.01, 0.02, 0.03, 0.05])
def test_a_wheel_faster_than_the_loop_gives_no_gains(time_constant: float) -> None:
    """A 20 ms motor at 10 Hz: the fit ran to its edge, the describing function read K_u
    about five times too high from a two-tick limit cycle, and --apply made the loop
    unstable (160 % overshoot); a 10-30 ms motor fitted a gain 6-50x the true one."""
    fast = plant.MotorParams(time_constant=time_constant)
    pp = plant.PlantParams(left=fast, right=fast)
    tune = Tune("left", "relay", TARGET, 60.0, 8.0, 0.0, hysteresis=0.3)
    trace = simulate(tune, plant_params=pp).trace
    with pytest.raises(ValueError, match="responds faster than the loop can identify"):
        relay_result(trace)
    # the default motor (70 ms) is still tuned from its model
    assert relay_tuning().basis == "model"
