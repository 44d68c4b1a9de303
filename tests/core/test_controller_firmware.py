"""robotd.core.controller reacting to the firmware's own report: commands not applied, device
reboots (epoch changes), and PID steps that refuse to overflow."""

from __future__ import annotations

import json
import math

import pytest

from robotd.core import controller_state
from robotd.core.controller import CmdVel, Controller, Goal, Telemetry, TickInput, TickOutput
from robotd.core.pid import Pid
from tests.core.test_controller import Robot, T

V_MAX = 0.5  # default limits
A_MAX = 1.0  # m/s^2, the default max acceleration


def drive(
    ticks: int,
    *,
    v: float = 0.3,
    applying: bool = True,
    epoch: int = 0,
    ctl: Controller | None = None,
    robot: Robot | None = None,
    start: int = 0,
    firmware_stuck: bool = False,
) -> tuple[Controller, Robot, list[TickOutput]]:
    """Closed loop with cmd_vel (v, 0) every tick. While the firmware does not apply our
    commands the plant gets PWM 0 (its watchdog), or with ``firmware_stuck`` the last PWM it
    applied."""
    ctl = ctl if ctl is not None else Controller()
    robot = robot if robot is not None else Robot()
    outs: list[TickOutput] = []
    applied = getattr(robot, "applied", (0, 0))
    for k in range(start, start + ticks):
        now = k * T
        out = ctl.tick(
            TickInput(now, robot.telemetry(), True, (CmdVel(v, 0.0, now),),
                      firmware_applying=applying, epoch=epoch)
        )
        outs.append(out)
        if applying:
            applied = (out.pwm_left, out.pwm_right)
        elif not firmware_stuck:
            applied = (0, 0)
        robot.step(*applied)
    robot.applied = applied  # type: ignore[attr-defined]
    return ctl, robot, outs


def _kinds(outs: list[TickOutput], kind: str) -> list[str]:
    return [e.detail for o in outs for e in o.events if e.kind == kind]


def test_not_applying_holds_the_wheels_without_windup() -> None:
    ctl, robot, _ = drive(30)
    _, _, held = drive(20, applying=False, ctl=ctl, robot=robot, start=30)
    for o in held:
        assert (o.pwm_left, o.pwm_right) == (0, 0)
        assert o.left.i == 0.0 and o.right.i == 0.0  # nothing integrates against a dead motor
        assert ctl.state.pid_left.integral == 0.0 and ctl.state.pid_right.integral == 0.0


@pytest.mark.parametrize("stuck", [False, True])
def test_resume_is_limited_from_the_measured_velocity(stuck: bool) -> None:
    ctl, robot, _ = drive(30)
    _, robot, held = drive(50, applying=False, ctl=ctl, robot=robot, start=30,
                           firmware_stuck=stuck)
    measured = held[-1].v
    if stuck:
        assert measured == pytest.approx(0.3, abs=0.05)  # still moving on its own
    else:
        assert abs(measured) < 0.01  # coasted to rest
    _, _, resumed = drive(60, ctl=ctl, robot=robot, start=80)
    # The first resumed tick steps from what the robot does, at most the acceleration limit.
    assert abs(resumed[0].limited_v - measured) <= A_MAX * T + 1e-9
    prev = measured
    for o in resumed:
        assert o.limited_v <= V_MAX and o.v <= V_MAX
        assert abs(o.limited_v - prev) <= A_MAX * T + 1e-9
        prev = o.limited_v
    # No worse than a start from rest (no wound-up integrator pushing the wheels past it).
    _, _, fresh = drive(60)
    assert overshoot(resumed) <= overshoot(fresh) + 1e-6
    assert resumed[-1].v == pytest.approx(0.3, abs=0.03)


def overshoot(outs: list[TickOutput]) -> float:
    """The largest measured / target of a wheel driven forward."""
    return max(w.measured / w.target for o in outs for w in (o.left, o.right) if w.target > 1.0)


def test_not_applying_aborts_a_tuning_run() -> None:
    from robotd.core.controller import Tune

    ctl, robot = Controller(), Robot()
    ctl.tick(TickInput(0.0, robot.telemetry()))
    out = ctl.tick(TickInput(T, robot.telemetry(), commands=(
        Tune("left", "step", 5.0, 120.0, 2.0, T),)))
    assert out.mode == "tuning"
    out = ctl.tick(TickInput(2 * T, robot.telemetry(), firmware_applying=False))
    assert out.mode == "idle"
    assert [e.kind for e in out.events] == ["tune_aborted"]
    assert "firmware" in out.events[0].detail


def _at_rest_reboot(miss_first: bool) -> tuple[Controller, list[TickOutput]]:
    ctl, robot = Controller(), Robot()
    _, robot, _ = drive(20, ctl=ctl, robot=robot)  # travel some, so counts are far from 0
    outs = [ctl.tick(TickInput(k * T, robot.telemetry())) for k in range(20, 60)]
    pose = (outs[-1].x, outs[-1].y, outs[-1].theta)
    # The MCU restarts: counts from 0, its clock from near 0.
    us = 0
    k = 60
    if miss_first:  # the flagged sample came and went between two ticks
        us = 100_000
    for _ in range(10):
        outs.append(ctl.tick(TickInput(k * T, Telemetry(us, 0, 0), epoch=1)))
        us += 100_000
        k += 1
    after = (outs[-1].x, outs[-1].y, outs[-1].theta)
    assert math.dist(pose[:2], after[:2]) < 1e-3
    assert abs(after[2] - pose[2]) < 1e-3
    return ctl, outs


@pytest.mark.parametrize("miss_first", [False, True])
def test_reboot_at_rest_keeps_the_pose(miss_first: bool) -> None:
    ctl, outs = _at_rest_reboot(miss_first)
    assert len(_kinds(outs, "odometry_rebaselined")) == 1
    assert ctl.state.epoch == 1
    assert not _kinds(outs, "goal_aborted")  # no goal, nothing to abort


def test_reboot_during_a_goal_aborts_it() -> None:
    ctl, robot = Controller(), Robot()
    ctl.tick(TickInput(0.0, robot.telemetry(), commands=(Goal(1.0, 0.0, None, 0.0),)))
    for k in range(1, 10):
        out = ctl.tick(TickInput(k * T, robot.telemetry()))
        robot.step(out.pwm_left, out.pwm_right)
    assert out.mode == "goal"
    out = ctl.tick(TickInput(10 * T, Telemetry(5000, 0, 0), epoch=1))
    aborted = [e.detail for e in out.events if e.kind == "goal_aborted"]
    assert len(aborted) == 1 and "rebooted" in aborted[0]
    assert out.mode == "idle" and out.goal is None


def test_pid_overflow_zeroes_that_wheel_with_a_fault(monkeypatch: pytest.MonkeyPatch) -> None:
    ctl, robot, _ = drive(10)
    real = Pid.step
    calls = {"n": 0}

    def overflowing(self: Pid, setpoint: float, measured: float, dt: float):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 1:  # the left wheel of the next tick
            raise ValueError("PID overflow: setpoint 1e308, measured -1e308 give p=inf")
        return real(self, setpoint, measured, dt)

    monkeypatch.setattr(Pid, "step", overflowing)
    out = ctl.tick(TickInput(10 * T, robot.telemetry(), commands=(CmdVel(0.3, 0.0, 10 * T),)))
    faults = [e.detail for e in out.events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].startswith("left wheel: PID overflow")
    assert out.pwm_left == 0 and out.pwm_right != 0
    assert ctl.state.pid_left.integral == 0.0


def test_tick_input_new_fields_round_trip_and_old_dicts_read() -> None:
    inp = TickInput(1.5, Telemetry(1, 2, 3), firmware_applying=False, epoch=3)
    assert TickInput.from_dict(json.loads(json.dumps(inp.to_dict()))) == inp
    old = inp.to_dict()
    del old["firmware_applying"], old["epoch"]
    back = TickInput.from_dict(old)
    assert back.firmware_applying is True and back.epoch == 0
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="epoch"):
            TickInput(0.0, epoch=bad)  # type: ignore[arg-type]


def test_controller_state_epoch_round_trips_and_old_states_read() -> None:
    ctl, _ = _at_rest_reboot(False)
    d = json.loads(json.dumps(ctl.export_state()))
    assert d["epoch"] == 1
    assert Controller.restore(ctl.params, d).export_state() == d
    del d["epoch"]  # a state written before reboots were tracked
    assert controller_state.from_dict(d).epoch == 0
    with pytest.raises(ValueError, match="epoch"):
        controller_state.from_dict({**d, "epoch": -2})
