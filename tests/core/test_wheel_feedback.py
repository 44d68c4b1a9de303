"""Each wheel's PID loop at its two ends: the measured wheel speed it regulates (from that
wheel's own C) and its output G made the integer PWM (rounded, not truncated)."""

from __future__ import annotations

import math

import pytest

from robotd.core.controller import Controller, Telemetry, TickInput
from robotd.core.drive import wheel_pwm
from robotd.core.odometry import Odometry
from robotd.core.params import ControllerParams
from robotd.core.pid import Pid, PidParams


def test_measured_wheel_speeds_use_each_wheels_own_counts_per_rev() -> None:
    # The course's D_L = 2 pi r / C_L * N_L: with C_L = 100 and C_R = 200, 100 left and 200
    # right pulses in 0.1 s are one turn of each wheel: w_L = w_R = 2 pi / 0.1 = 20 pi rad/s.
    odo = Odometry(5.0, 20.0, 100, 200)
    odo.update(0, 0, 0)
    upd = odo.update(100, 200, 100_000)
    assert upd.w_left == pytest.approx(20 * math.pi)
    assert upd.w_right == pytest.approx(20 * math.pi)
    assert upd.v == pytest.approx(100 * math.pi)  # r (w_R + w_L) / 2: 10 pi cm in 0.1 s
    assert upd.w == pytest.approx(0.0, abs=1e-12)
    # the other way round: now the left wheel turns twice as fast as the right one
    odo = Odometry(5.0, 20.0, 200, 100)
    odo.update(0, 0, 0)
    upd = odo.update(100, 200, 100_000)
    assert (upd.w_left, upd.w_right) == pytest.approx((10 * math.pi, 40 * math.pi))


def test_the_controller_measures_each_wheel_with_its_own_counts_per_rev() -> None:
    # what each wheel's PID is fed (WheelOutput.measured), through the controller's geometry
    params = ControllerParams(geometry={"counts_per_rev_left": 300.0,
                                        "counts_per_rev_right": 600.0})
    ctl = Controller(params)
    ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, ()))
    out = ctl.tick(TickInput(0.1, Telemetry(100_000, 30, 30), True, ()))
    assert out.left.measured == pytest.approx(2 * math.pi * 30 / 300 / 0.1)  # 2 pi rad/s
    assert out.right.measured == pytest.approx(2 * math.pi * 30 / 600 / 0.1)  # pi rad/s


@pytest.mark.parametrize(("g", "pwm"), [(10.6, 11), (10.4, 10), (-10.6, -11), (-10.4, -10)])
def test_pid_output_is_rounded_into_the_pwm(g: float, pwm: int) -> None:
    # the course's G = Kp eP with Kp = 1 (no I, D, feedforward): eP = target - measured = g
    params = ControllerParams()
    out = wheel_pwm(params, Pid(PidParams(kp=1.0)), 0, g, 0.0, 0.1)
    assert out.pwm == pwm  # rounded to the nearest: truncating gave 10 and -10
    assert isinstance(out.pwm, int)
