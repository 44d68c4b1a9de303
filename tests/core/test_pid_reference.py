"""The PID's reference model (``reference_tau``): the loop corrects only what the wheel does
differently from a first-order wheel under the feedforward, so a step does not overshoot."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from robotd.core.controller import ControllerParams, Tune
from robotd.core.pid import Pid, PidParams
from robotd.tuning_session import relay_result, step_result, with_gains
from robotd.tuning_sim import simulate

TAU, DT = 0.07, 0.1


def mean_first_order(x0: float, target: float, tau: float, dt: float) -> tuple[float, float]:
    """(mean over dt, value at dt) of x' = (target - x)/tau from x0: the plant, integrated
    independently of the PID's own formula (fine Euler steps)."""
    n = 10_000
    h = dt / n
    x, total = x0, 0.0
    for _ in range(n):
        x += (target - x) * h / tau
        total += x * h
    return total / dt, x


def test_a_wheel_exactly_like_the_model_leaves_nothing_to_correct() -> None:
    # Exact feedforward for a wheel whose speed is `ff_velocity`^-1 * PWM: the feedforward alone
    # makes the step, and the model predicts every measurement, so P, I and D stay ~0.
    pid = Pid(PidParams(kp=12.0, ki=20.0, kd=0.1, ff_velocity=10.0, reference_tau=TAU))
    speed = measured = 0.0
    for k in range(12):
        setpoint = 8.0 if k < 6 else 3.0  # a step up, then a step down
        out = pid.step(setpoint, measured, DT)
        assert abs(out.error) < 1e-3, (k, out)
        assert out.output == pytest.approx(10.0 * setpoint, abs=0.05)
        measured, speed = mean_first_order(speed, out.output / 10.0, TAU, DT)


def test_without_the_model_the_same_loop_kicks_and_overshoots() -> None:
    pid = Pid(PidParams(kp=12.0, ki=20.0, ff_velocity=10.0))
    speed = measured = 0.0
    peak = 0.0
    for _ in range(15):
        out = pid.step(8.0, measured, DT)
        measured, speed = mean_first_order(speed, out.output / 10.0, TAU, DT)
        peak = max(peak, measured)
    assert peak > 8.0 * 1.2  # the course's table: Kp raises overshoot


def test_autotuned_step_on_the_simulated_wheel() -> None:
    """What `robotctl tune --apply` sets (gentler rule + fitted time constant) on the simulated
    base's wheel: the step meets the benchmark's goals; the same gains without the model don't."""
    params = ControllerParams()
    tuned = relay_result(simulate(Tune("left", "relay", 8.0, 60.0, 8.0, 0.0, hysteresis=0.3),
                                  params).trace)
    assert tuned.model is not None
    assert tuned.model.time_constant == pytest.approx(0.07, rel=0.1)
    gains = tuned.gains["tyreus-luyben"].parallel

    def step(reference_tau: float | None) -> tuple[float, float, float]:
        p = with_gains(params, "left", gains, reference_tau)
        r = step_result(simulate(Tune("left", "step", 8.0, 255.0, 3.0, 0.0), p).trace)
        settle = r.ticks(r.metrics.settling_time)
        return r.metrics.overshoot, math.inf if settle is None else settle, r.steady_state_error

    overshoot, settling, error = step(tuned.model.time_constant)
    assert overshoot <= 5.0 and settling <= 5 and abs(error) <= 0.08  # 1 % of 8 rad/s
    bare_overshoot, _, _ = step(0.0)  # the same gains without the model
    assert bare_overshoot > 4 * max(overshoot, 1.0)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "fast"])
def test_bad_reference_tau_is_refused_by_name(bad: object) -> None:
    with pytest.raises(ValidationError, match="reference_tau"):
        PidParams(reference_tau=bad)  # type: ignore[arg-type]


def test_the_model_state_replays() -> None:
    params = PidParams(kp=5.0, ki=10.0, ff_velocity=10.0, reference_tau=TAU)
    first, measured = Pid(params), [0.0, 2.5, 5.0, 6.5, 7.4, 7.8]
    outs = [first.step(8.0, m, DT) for m in measured[:3]]
    again = Pid(params, first.state)  # restart from the snapshot
    assert [again.step(8.0, m, DT) for m in measured[3:]] == [
        first.step(8.0, m, DT) for m in measured[3:]
    ]
    assert outs[0].error == 0.0  # the first step starts the model at the measurement
