"""PID safety: no permanent offset with Ki = 0, and nothing non-finite is ever remembered."""

from __future__ import annotations

import math

import pytest

from robotd.core.params import default_wheel_pid
from robotd.core.pid import AntiWindup, Pid, PidParams
from robotd.sim.plant import MotorParams, WheelState, step_wheel

TARGET = 6.1  # rad/s
DT = 0.1


def _run(pid: Pid, motor: MotorParams, wheel: WheelState, seconds: float,
         load: float) -> WheelState:
    for _ in range(round(seconds / DT)):
        out = pid.step(TARGET, wheel.speed, DT)
        wheel = step_wheel(motor, wheel, round(out.output), load, DT)
    return wheel


def test_ki_zero_with_back_calculation_has_no_offset_after_a_load() -> None:
    """The course's Ziegler-Nichols "P" row (Ki = 0) with back-calculation anti-windup: a 3 s
    load that saturates the output must not leave a correction in an integral that never
    bleeds off."""
    params = default_wheel_pid().model_copy(update={
        "ki": 0.0, "kp": 5.0, "output_min": -110.0, "output_max": 110.0,
        "anti_windup": AntiWindup.BACK_CALCULATION,
    })
    pid, motor = Pid(params), MotorParams()
    wheel = _run(pid, motor, WheelState(), 3.0, 0.0)
    before = wheel.speed
    assert not pid.step(TARGET, wheel.speed, DT).saturated
    wheel = _run(pid, motor, wheel, 3.0, 0.15)  # a load that saturates the output
    assert pid.step(TARGET, wheel.speed, DT).saturated
    assert pid.state.integral == 0.0
    wheel = _run(pid, motor, wheel, 3.0, 0.0)
    assert wheel.speed == pytest.approx(TARGET, rel=0.02)
    assert wheel.speed == pytest.approx(before, rel=1e-6)


def test_back_calculation_still_bleeds_the_integral_with_ki() -> None:
    pid = Pid(PidParams(kp=1.0, ki=1.0, output_min=-1.0, output_max=1.0,
                        anti_windup=AntiWindup.BACK_CALCULATION))
    for _ in range(50):
        pid.step(100.0, 0.0, 0.1)
    assert pid.state.integral < 50 * 0.1 * 100.0  # corrected, not the raw sum


@pytest.mark.parametrize(("setpoint", "measured"), [(1e308, -1e308), (-1e308, 1e308)])
def test_finite_but_overflowing_inputs_are_refused_and_the_state_kept(
        setpoint: float, measured: float) -> None:
    pid = Pid(PidParams(kp=2.0, ki=1.0, kd=0.5))
    pid.step(1.0, 0.5, 0.1)
    state = pid.state
    with pytest.raises(ValueError, match="PID overflow"):
        pid.step(setpoint, measured, 0.1)
    assert pid.state == state
    assert all(v is None or math.isfinite(v) for v in state.to_dict().values())


@pytest.mark.parametrize("field", ["kp", "ki", "kd"])
def test_gains_are_bounded(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        PidParams(**{field: 1e308})
