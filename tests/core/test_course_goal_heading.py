"""A goal heading under ``goal.method = "course"``: the course's Go To Pose reaches the
position only, so a goal with theta is refused, naming why (it had been accepted, the heading
dropped, and the goal reported reached "with" it while the robot faced elsewhere)."""

from __future__ import annotations

from robotd.core.controller import Controller, Goal, Telemetry, TickInput
from robotd.core.params import ControllerParams, GoalParams


def _first_goal_tick(method: str, theta: float | None) -> tuple[Controller, object]:
    ctl = Controller(ControllerParams(goal=GoalParams(method=method)))
    ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, ()))
    out = ctl.tick(TickInput(0.1, Telemetry(100_000, 0, 0), True, (Goal(0.5, 0.0, theta, 0.1),)))
    return ctl, out


def test_a_goal_heading_is_refused_by_the_course_method() -> None:
    _, out = _first_goal_tick("course", 1.57)
    kinds = [(e.kind, e.detail, e.command) for e in out.events]
    assert kinds == [("rejected", 'goal with theta=1.57 refused: goal.method "course" (the '
                      "course's Go To Pose) reaches the position only; send the goal without "
                      'theta, or use goal.method "polar"', 0)]
    assert out.mode == "idle" and out.goal is None
    assert out.pwm_left == out.pwm_right == 0


def test_the_course_method_takes_a_goal_without_heading_and_polar_one_with() -> None:
    for method, theta in (("course", None), ("polar", 1.57)):
        _, out = _first_goal_tick(method, theta)
        assert [e.kind for e in out.events] == ["goal_accepted"], method
        assert out.mode == "goal" and out.goal is not None


def test_a_refused_goal_leaves_the_running_one_alone() -> None:
    ctl = Controller(ControllerParams(goal=GoalParams(method="course")))
    ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, ()))
    ctl.tick(TickInput(0.1, Telemetry(100_000, 0, 0), True, (Goal(0.5, 0.0, None, 0.1),)))
    out = ctl.tick(TickInput(0.2, Telemetry(200_000, 0, 0), True, (Goal(0.0, 0.5, 1.0, 0.2),)))
    assert [e.kind for e in out.events] == ["rejected"]  # not preempted: no goal_aborted
    assert out.mode == "goal" and out.goal is not None and out.goal.x == 0.5
