"""Go-to-pose: the course's algorithm on worked numbers, and the polar controller converging."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core.goto import (
    TURN_COAST,
    CourseGoToParams,
    Goal,
    GoalProgress,
    PolarGoToParams,
    braking_speed,
    go_to_pose,
    go_to_pose_course,
    limit_rotation,
    progress_step,
    scale_to_limits,
)
from robotd.core.kinematics import wheel_speeds
from robotd.core.odometry import Pose, integrate

PI = math.pi
# The course's robot (cm): r = 5, b = 20; unit gains and loose limits so the steps show through.
COURSE = CourseGoToParams(
    radius=5.0,
    track=20.0,
    k_v=1.0,
    k_w=1.0,
    max_linear=10.0,
    max_angular=10.0,
    position_tolerance=0.5,
)


# --- 1. the course's Go To Pose ---------------------------------------------------------------


def test_course_goto_worked_example() -> None:
    # Robot at (0, 0, 0), goal (1, 1).
    s = go_to_pose_course(Pose(0, 0, 0), 1.0, 1.0, COURSE)
    assert s.alpha == pytest.approx(PI / 4)  # 1. alpha = atan2(1 - 0, 1 - 0)
    assert s.rotation == pytest.approx(PI / 4)  # 2. alpha - theta; 3. below pi/2: unchanged
    assert s.distance == pytest.approx(math.sqrt(2))
    assert s.v == pytest.approx(math.sqrt(2))  # 4. v = k_v * distance
    assert s.w == pytest.approx(PI / 4)  # w = k_w * rotation
    # 5. w_left = (v - b/2 w)/r, w_right = (v + b/2 w)/r
    assert s.w_left == pytest.approx((math.sqrt(2) - 10 * PI / 4) / 5)
    assert s.w_right == pytest.approx((math.sqrt(2) + 10 * PI / 4) / 5)
    assert not s.reached


def test_course_goto_theta_greater_than_alpha_rotates_negatively() -> None:
    s = go_to_pose_course(Pose(0, 0, PI / 2), 1.0, 1.0, COURSE)
    assert s.alpha == pytest.approx(PI / 4)
    assert s.rotation == pytest.approx(-PI / 4)  # theta > alpha: negative rotation
    assert s.w < 0 and s.w_left > s.w_right


def test_course_goto_goal_behind_is_limited_to_a_quarter_turn() -> None:
    s = go_to_pose_course(Pose(0, 0, 0), -1.0, -1.0, COURSE)
    assert s.alpha == pytest.approx(-3 * PI / 4)
    assert s.rotation == pytest.approx(-PI / 2)  # |-3pi/4| > pi/2: limited to -pi/2
    s = go_to_pose_course(Pose(0, 0, 0), -1.0, 0.0, COURSE)
    assert s.alpha == pytest.approx(PI) and s.rotation == pytest.approx(PI / 2)
    assert limit_rotation(3.0) == PI / 2 and limit_rotation(-3.0) == -PI / 2
    assert limit_rotation(0.3) == 0.3


def test_course_goto_rotation_is_wrapped() -> None:
    # theta = -3pi/4, alpha = 3pi/4: alpha - theta = 3pi/2, i.e. a quarter turn clockwise.
    s = go_to_pose_course(Pose(0, 0, -3 * PI / 4), -1.0, 1.0, COURSE)
    assert s.alpha == pytest.approx(3 * PI / 4)
    assert s.rotation == pytest.approx(-PI / 2)


def test_course_goto_saturates_and_stops_at_the_goal() -> None:
    far = go_to_pose_course(Pose(0, 0, 0), 100.0, 0.0, COURSE)
    assert far.v == 10.0 and far.w == 0.0 and far.w_left == far.w_right == 2.0
    fast_turn = CourseGoToParams(radius=5.0, track=20.0, k_w=100.0, max_angular=1.0)
    assert go_to_pose_course(Pose(0, 0, 0), 0.0, 1.0, fast_turn).w == 1.0
    near = go_to_pose_course(Pose(1, 1, 0), 1.2, 1.2, COURSE)
    assert near.reached and (near.v, near.w, near.w_left, near.w_right) == (0, 0, 0, 0)


def test_course_goto_loop_reaches_the_goal() -> None:
    """The course's 'first approach': update odometry, update kinematics, until reached."""
    for start, goal in [(Pose(0, 0, 0), (100.0, 50.0)), (Pose(0, 0, 0), (-80.0, -10.0))]:
        pose, dt = start, 0.1
        for _ in range(2000):
            s = go_to_pose_course(pose, *goal, COURSE)
            if s.reached:
                break
            pose = integrate(pose, s.w_left * 5 * dt, s.w_right * 5 * dt, 20.0)
        assert s.reached
        assert math.dist((pose.x, pose.y), goal) <= COURSE.position_tolerance


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"radius": 0.0}, "radius"),
        ({"k_v": -1.0}, "k_v"),
        ({"max_angular": float("nan")}, "max_angular"),
        ({"position_tolerance": -0.1}, "position_tolerance"),
        ({"k_w": True}, "k_w"),
    ],
)
def test_course_params_validation(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        CourseGoToParams(**{"radius": 5.0, "track": 20.0, **kwargs})


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"k_v": 2.0, "k_w": 1.5}, r"k_v must be < min\(k_w\*pi/2, max_angular\) = 2,"),
    ({"k_v": 2.0, "k_w": 1.2, "max_angular": 5.0}, r"= 1.88496"),
])
def test_course_gains_that_circle_the_goal_are_refused(kwargs: dict[str, float],
                                                       words: str) -> None:
    """k_v 2 against k_w 1.5 had orbited the goal at 2.8 cm until the progress check aborted
    it: the bearing moves as k_v sin(alpha) - w, which is 0 at some alpha != 0 then."""
    with pytest.raises(ValueError, match=words):
        CourseGoToParams(**{"radius": 5.0, "track": 20.0, **kwargs})



def test_course_goal_with_gains_just_under_the_bound_is_reached_from_anywhere() -> None:
    """k_v just under k_w pi/2 and max_angular: every goal around is reached (it spirals in,
    none circles); a k_v above k_w is no orbit by itself."""
    params = CourseGoToParams(radius=0.033, track=0.16, k_v=1.95, k_w=1.5, max_linear=0.3,
                              max_angular=2.0, position_tolerance=0.02)
    for k in range(24):
        angle = 2 * PI * k / 24
        x, y, th = 0.0, 0.0, 0.0
        goal = (0.2 * math.cos(angle), 0.2 * math.sin(angle))
        for _step in range(2000):  # 20 s at 10 ms
            s = go_to_pose_course(Pose(x, y, th), *goal, params)
            if s.reached:
                break
            th += s.w * 0.01
            x += s.v * math.cos(th) * 0.01
            y += s.v * math.sin(th) * 0.01
        assert s.reached, (k, goal, (x, y, th))


def test_course_goto_alpha_is_in_the_wrap_range() -> None:
    # the goal straight behind: atan2(-0.0, -1) is -pi, which (-pi, pi] writes as pi
    for gy in (0.0, -0.0):
        step = go_to_pose_course(Pose(1.0, 0.0, 0.0), 0.0, gy, COURSE)
        assert step.alpha == PI
        assert step.rotation == PI / 2  # step 3's limit, the sign of the wrapped rotation


def test_course_goto_rejects_bad_goal() -> None:
    with pytest.raises(ValueError, match="goal_y"):
        go_to_pose_course(Pose(), 1.0, float("nan"), COURSE)


# --- 2. the polar controller ------------------------------------------------------------------

POLAR = PolarGoToParams()  # Siegwart's k_rho = 3, k_beta = -1.5, k_alpha 8 raised to 12; SI
R_WHEEL, TRACK = 0.035, 0.2


def test_polar_params_stability_conditions() -> None:
    assert POLAR.k_alpha + 5 / 3 * POLAR.k_beta - 2 / PI * POLAR.k_rho > 0
    with pytest.raises(ValueError, match="k_rho"):
        PolarGoToParams(k_rho=0.0)
    with pytest.raises(ValueError, match="k_beta"):
        PolarGoToParams(k_beta=0.5)
    with pytest.raises(ValueError, match="k_alpha"):
        PolarGoToParams(k_rho=3.0, k_alpha=2.5)
    with pytest.raises(ValueError, match="strong stability"):
        PolarGoToParams(k_rho=1.0, k_alpha=2.0, k_beta=-1.0)  # 2 - 5/3 - 2/pi < 0
    with pytest.raises(ValueError, match="max_linear"):
        PolarGoToParams(max_linear=-1.0)
    with pytest.raises(ValueError, match="heading_tolerance"):
        PolarGoToParams(heading_tolerance=float("inf"))
    with pytest.raises(ValueError, match="allow_reverse"):
        PolarGoToParams(allow_reverse="yes")  # type: ignore[arg-type]


def test_polar_coordinates_worked_example() -> None:
    # Robot at the origin facing +x, goal (1, 1) facing +y.
    r = go_to_pose(Pose(0, 0, 0), Goal(1, 1, PI / 2), POLAR)
    assert r.direction == 1
    assert r.rho == pytest.approx(math.sqrt(2))
    assert r.alpha == pytest.approx(PI / 4)  # -theta + atan2(dy, dx)
    assert r.beta == pytest.approx(PI / 4)  # theta_goal - theta - alpha
    assert r.heading_error == pytest.approx(PI / 2)
    raw_v, raw_w = 3 * math.sqrt(2), POLAR.k_alpha * PI / 4 - 1.5 * PI / 4
    scale = min(POLAR.max_linear / raw_v, POLAR.max_angular / raw_w)
    assert (r.v, r.w) == pytest.approx((raw_v * scale, raw_w * scale))
    assert r.v / r.w == pytest.approx(raw_v / raw_w)  # curvature kept


def test_polar_goal_behind_drives_backwards() -> None:
    r = go_to_pose(Pose(0, 0, 0), Goal(-1, 0, 0), POLAR)
    assert r.direction == -1 and r.v < 0
    assert r.alpha == pytest.approx(0.0) and r.beta == pytest.approx(0.0)
    assert r.w == pytest.approx(0.0)
    forward_only = PolarGoToParams(allow_reverse=False)
    f = go_to_pose(Pose(0, 0, 0), Goal(-1, 0, 0), forward_only)
    assert f.direction == 1 and f.v > 0
    assert go_to_pose(Pose(), Goal(-1, 0), forward_only, direction=-1).direction == 1
    with pytest.raises(ValueError, match="direction"):
        go_to_pose(Pose(), Goal(1, 0), POLAR, direction=0)


def test_polar_final_turn_and_reached() -> None:
    turn = go_to_pose(Pose(1, 1, 0), Goal(1.005, 1, 1.0), POLAR)
    assert not turn.reached and turn.turning
    # the turn holds the position along the heading: 5 mm ahead at k_rho = 3
    assert turn.v == pytest.approx(3 * 0.005)
    assert turn.w == pytest.approx(POLAR.max_angular)  # far from the heading: full rate
    done = go_to_pose(Pose(1, 1, 0.99), Goal(1.005, 1, 1.0), POLAR)
    assert done.reached and (done.v, done.w) == (0.0, 0.0)
    position_only = go_to_pose(Pose(1, 1, 3.0), Goal(1.005, 1), POLAR)
    assert position_only.reached and position_only.heading_error is None


@given(
    v=st.floats(-100, 100),
    w=st.floats(-100, 100),
    vmax=st.floats(0.01, 10),
    wmax=st.floats(0.01, 10),
)
def test_scale_to_limits_keeps_curvature(v: float, w: float, vmax: float, wmax: float) -> None:
    v2, w2 = scale_to_limits(v, w, vmax, wmax)
    assert abs(v2) <= vmax and abs(w2) <= wmax
    assert v2 * w == pytest.approx(w2 * v, rel=1e-9, abs=1e-9)  # same w/v
    if v != 0.0:
        assert math.copysign(1.0, v2) == math.copysign(1.0, v)  # never reversed


def _drive(
    start: Pose, goal: Goal, params: PolarGoToParams, dt: float, lock: bool, t_max: float
) -> tuple[bool, Pose, float, list[tuple[float, float, int]]]:
    pose, t, direction, turning, log = start, 0.0, None, False, []
    while t < t_max:
        res = go_to_pose(pose, goal, params, direction if lock else None, turning)
        if lock:
            direction = res.direction
        turning = res.turning
        # the final turn's position hold is no drive: logged with direction 0
        log.append((res.v, res.w, 0 if turning else res.direction))
        if res.reached:
            return True, pose, t, log
        w_left, w_right = wheel_speeds(res.v, res.w, R_WHEEL, TRACK)
        pose = integrate(pose, w_left * R_WHEEL * dt, w_right * R_WHEEL * dt, TRACK, "exact")
        t += dt
    return False, pose, t, log


coordinate = st.floats(-2.0, 2.0)
angle = st.floats(-PI, PI)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    start=st.builds(Pose, coordinate, coordinate, angle),
    goal=st.builds(Goal, coordinate, coordinate, st.one_of(st.none(), angle)),
    dt=st.floats(0.01, 0.1),
    lock=st.booleans(),
)
def test_polar_controller_converges_from_any_start(
    start: Pose, goal: Goal, dt: float, lock: bool
) -> None:
    # Bounded simulated time: the farthest goal is 4*sqrt(2) m away, at most 0.3 m/s.
    reached, pose, _t, log = _drive(start, goal, POLAR, dt, lock, t_max=60.0)
    assert reached, (start, goal, dt, pose)
    assert math.dist((pose.x, pose.y), (goal.x, goal.y)) <= POLAR.position_tolerance
    if goal.theta is not None:
        assert abs(math.remainder(goal.theta - pose.theta, 2 * PI)) <= POLAR.heading_tolerance
    for v, w, _ in log:  # never beyond the limits
        assert abs(v) <= POLAR.max_linear and abs(w) <= POLAR.max_angular
    # Strong stability: the direction chosen at the start is kept (no back-and-forth).
    moving = [d for v, _w, d in log if v != 0.0 and d != 0]
    assert len(set(moving)) <= 1


def test_polar_backwards_goal_never_turns_around() -> None:
    reached, pose, _t, log = _drive(Pose(0, 0, 0), Goal(-1.0, 0.3, 0.0), POLAR, 0.05, True, 60.0)
    assert reached
    assert all(v <= 0.0 for v, _w, _d in log)
    assert abs(pose.theta) <= POLAR.heading_tolerance


def test_braking_profiles_stop_within_what_is_left() -> None:
    # v * lag + v^2 / (2 a) is the distance left: worked for 0.1 m at 0.8 m/s^2, lag 0.15 s
    v = braking_speed(0.1, 0.8, 0.15)
    assert v == pytest.approx(0.8 * (math.sqrt(0.15**2 + 2 * 0.1 / 0.8) - 0.15))
    assert v * 0.15 + v * v / (2 * 0.8) == pytest.approx(0.1)
    assert braking_speed(0.0, 0.8, 0.15) == 0.0
    # near the goal the robot drives at the profile, not the law's exponential k_rho * rho
    r = go_to_pose(Pose(0, 0, 0), Goal(0.05, 0.0), POLAR)
    assert r.v == pytest.approx(braking_speed(0.05, POLAR.brake_linear, POLAR.brake_lag))
    assert r.v > POLAR.k_rho * 0.05
    # and the final turn at the angular profile, aimed TURN_COAST short of the heading
    t = go_to_pose(Pose(0, 0, 0), Goal(0.0, 0.0, 0.2), POLAR)
    assert t.w == pytest.approx(
        braking_speed(0.2 - TURN_COAST, POLAR.brake_angular, POLAR.brake_lag))


def test_hysteresis_at_the_tolerance_boundary() -> None:
    tol = POLAR.position_tolerance
    goal = Goal(0.0, 0.0, 1.0)
    just_out = Pose(-1.5 * tol, 0.0, 0.0)  # between tol and tol * (1 + hysteresis)
    assert not go_to_pose(just_out, goal, POLAR).turning  # driving: stays driving
    assert go_to_pose(just_out, goal, POLAR, turning=True).turning  # turning: stays turning
    far = Pose(-2.5 * tol, 0.0, 0.0)
    assert not go_to_pose(far, goal, POLAR, turning=True).turning  # beyond the band: drives
    # reached needs the offset along the heading within the tolerance itself, not the band
    ahead = go_to_pose(Pose(-1.5 * tol, 0.0, 0.0), Goal(0.0, 0.0, 0.0), POLAR, turning=True)
    assert not ahead.reached and ahead.v > 0.0 and ahead.w == 0.0
    assert go_to_pose(Pose(-0.5 * tol, 0.0, 1.0), goal, POLAR, turning=True).reached
    # sideways the turn can do nothing: within the band, with the heading, it is reached
    beside = go_to_pose(Pose(0.0, 1.5 * tol, 0.0), Goal(0.0, 0.0, 0.0), POLAR, turning=True)
    assert beside.reached and (beside.v, beside.w) == (0.0, 0.0)
    assert beside.distance == pytest.approx(1.5 * tol)


@pytest.mark.parametrize("weak", [0.5, 0.6, 0.7, 0.8, 0.9])
def test_a_pivot_that_drifts_sideways_still_reaches(weak: float) -> None:
    """A weak left wheel (it turns `weak` of what it is asked): the turn on the spot drifts.
    Every goal is reached, within the band; before, 11 of these 120 stopped short with
    v = w = 0 (drifted sideways beyond the tolerance, the heading in its own)."""
    band = POLAR.position_tolerance * (1.0 + POLAR.hysteresis)
    dt = 0.05
    for k in range(24):
        goal = Goal(0.5, 0.2, -PI + k * 2.0 * PI / 24)
        pose, direction, turning, t = Pose(), None, False, 0.0
        while True:
            res = go_to_pose(pose, goal, POLAR, direction, turning)
            direction, turning = res.direction, res.turning
            if res.reached:
                break
            assert t < 30.0, (weak, goal, pose, res)
            w_left, w_right = wheel_speeds(res.v, res.w, R_WHEEL, TRACK)
            pose = integrate(pose, weak * w_left * R_WHEEL * dt, w_right * R_WHEEL * dt,
                             TRACK, "exact")
            t += dt
        assert math.dist((pose.x, pose.y), (goal.x, goal.y)) <= band
        assert abs(math.remainder(goal.theta - pose.theta, 2 * PI)) <= POLAR.heading_tolerance


def test_turning_state_never_chatters_on_a_drifting_pivot() -> None:
    """A pivot whose centre drifts back and forth across the tolerance: one switch at most."""
    tol, goal, turning, switches = POLAR.position_tolerance, Goal(0.0, 0.0, 3.0), False, 0
    for k in range(40):
        x = -tol * (1.0 + 0.3 * math.sin(k))  # oscillates around the boundary
        r = go_to_pose(Pose(x, 0.0, 0.05 * k), goal, POLAR, turning=turning)
        switches += r.turning != turning
        turning = r.turning
    assert switches <= 1


def test_progress_is_coming_closer_within_the_timeout() -> None:
    def step(progress: GoalProgress | None, distance: float, heading: float | None,
             now: float) -> tuple[GoalProgress, bool]:
        return progress_step(progress, distance, heading, now, min_distance=0.02,
                             min_angle=0.1, timeout=10.0)

    start, stalled = step(None, 1.0, -0.5, 0.0)  # the goal's first tick
    assert (start, stalled) == (GoalProgress(1.0, 0.5, 0.0), False)
    assert step(start, 0.99, 0.45, 10.0) == (start, False)  # not yet over the timeout
    assert step(start, 0.99, 0.45, 10.01) == (start, True)  # 1 cm and 0.05 rad: stalled
    assert step(start, 1.5, 0.5, 10.01) == (start, True)  # moving away is no progress
    assert step(start, 0.98, 0.5, 10.01) == (GoalProgress(0.98, 0.5, 10.01), False)
    # the final turn on the spot: no closer, but the heading error shrinks
    assert step(start, 1.0, -0.4, 5.0) == (GoalProgress(1.0, 0.4, 5.0), False)
    course, _ = step(None, 1.0, None, 0.0)  # no goal heading: distance only
    assert step(course, 1.0, None, 10.01) == (course, True)
