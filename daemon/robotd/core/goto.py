"""Go-to-pose: the course's algorithm, and a polar controller that also reaches the heading.

1. ``go_to_pose_course``: the course's algorithm "Go To Pose", step by step:
   1. objective orientation alpha = atan2(y_goal - y, x_goal - x);
   2. rotation = alpha - theta, wrapped to (-pi, pi] (theta > alpha gives a negative rotation);
   3. "limit rotations above pi/2": |rotation| is clamped to pi/2 (the sign is kept), so a goal
      behind makes the robot turn at the rate of a quarter turn, not a half one;
   4. v = k_v * distance, w = k_w * rotation, each saturated to +-max_linear / +-max_angular;
   5. wheel angular speeds from (v, w) with ``kinematics.wheel_speeds``.
   The course drives until the goal is reached; here within ``position_tolerance`` (v = w = 0).

2. ``go_to_pose``: the polar law of Siegwart, Nourbakhsh & Scaramuzza, "Introduction to
   Autonomous Mobile Robots" (2nd ed., section 3.6.2.4). With dx, dy the goal minus the robot:
   rho = sqrt(dx^2 + dy^2), alpha = -theta + atan2(dy, dx), beta = theta_goal - theta - alpha;
   v = k_rho * rho, w = k_alpha * alpha + k_beta * beta. Locally exponentially stable when
   k_rho > 0, k_beta < 0, k_alpha - k_rho > 0; with the strong condition
   k_alpha + 5/3 k_beta - 2/pi k_rho > 0 alpha never leaves its half-plane, so the robot never
   changes direction on the way. When the goal is behind (alpha not in (-pi/2, pi/2]) the robot
   drives backwards: the forward direction is redefined as theta + pi (alpha, beta shifted by pi,
   v negated). Speed limits scale v and w together, which keeps the curvature w/v and therefore
   the path (saturation is a change of time scale, so the stability argument still holds).

   Time: the law's own speed k_rho * rho decays exponentially near the goal, and so would the
   final turn on the spot with w = k_heading * e. Both are raised to a braking profile (the
   speed from which the robot can still stop in what is left, at ``brake_linear`` m/s^2 and
   ``brake_angular`` rad/s^2, set below the limiter's accelerations so the stop is on time):
   |v| = max(k_rho * rho, min(max_linear, braking_speed(rho))) with the law's curvature w / v
   kept, and |w| = max(k_heading |e|, braking_speed(|e| - TURN_COAST)) on the spot. Again a
   change of time scale along the same path. The turn's profile aims ``TURN_COAST`` short of
   the goal heading: the robot arrives at the tolerance still turning (it lags its command)
   and its wheels coast on after "reached" (PWM 0), so a profile aimed at the heading itself
   stopped beyond it (a turn of 1.57 rad on the simulated base: reached at 1 rad/s measured,
   at rest 0.02-0.045 rad past the goal; with a slower motor, past the tolerance).

   Hysteresis: the turn on the spot starts once rho <= position_tolerance and goes on until
   rho > position_tolerance * (1 + hysteresis) (a pivot drifting at the boundary does not
   switch the robot between driving and turning every tick); the caller feeds ``turning``
   back as it does ``direction``.

   Reached: the turn on the spot controls the heading and the offset along the heading, not
   the offset sideways. The goal is reached once both are within their tolerances, so a pivot
   that drifted sideways ends with a position error of up to position_tolerance *
   (1 + hysteresis), never stuck short of it (ROS 2 Nav2's goal checker, ``stateful``, is
   laxer: once the position is reached only the heading counts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import NamedTuple

from robotd.core.angles import angle_diff, require_finite, wrap_angle
from robotd.core.kinematics import wheel_speeds
from robotd.core.limits import MAX_ANGULAR, MAX_LIMIT, MAX_LINEAR
from robotd.core.odometry import Pose

MIN_POSITION_TOLERANCE = 1e-3
"""m: a goal's position tolerance at least: one encoder count of a 66 mm wheel at 374 counts a
turn is 0.55 mm, and a tolerance under what the odometry resolves is never met (the robot
dithered at the goal until its progress check aborted it)."""
MIN_HEADING_TOLERANCE = 1e-3
"""rad: likewise for the heading (a count of one wheel turns the robot ~3.5 mrad)."""
TURN_COAST = 0.035
"""rad the robot turns on after the final turn on the spot is reached: the turn's braking
profile aims this short of the goal heading. On the simulated base (first-order motors, 70 ms),
32 turns on the spot of 0.055-3.1 rad ended a mean 0.022 rad past the heading aimed at the
heading itself, 0.010 aimed short; 22 of 32 ended beyond the tolerance with 0.1 s motors, none
aimed short. The bench's 20 goals: worst heading 2.3 -> 0.9 deg, time unchanged."""

__all__ = [
    "TURN_COAST",
    "CourseGoToParams",
    "GoToResult",
    "GoToStep",
    "Goal",
    "PolarGoToParams",
    "braking_speed",
    "go_to_pose",
    "go_to_pose_course",
    "limit_rotation",
    "scale_to_limits",
]

HALF_PI = math.pi / 2.0


def _check_fields(obj: object, *, positive: tuple[str, ...], nonnegative: tuple[str, ...] = (),
                  at_least: Mapping[str, float] | None = None,
                  at_most: Mapping[str, float] | None = None) -> None:
    """Every number finite; ``positive`` > 0, ``nonnegative`` >= 0, ``at_least`` >= its floor,
    ``at_most`` <= its bound (a magnitude: a negative gain's bound is its |value|'s)."""
    floors = at_least or {}
    bounds = at_most or {}
    for f in fields(obj):  # type: ignore[arg-type]
        if f.name == "allow_reverse":
            continue
        value = getattr(obj, f.name)
        value = require_finite(f.name, value)
        object.__setattr__(obj, f.name, value)
        if f.name in positive and value <= 0.0:
            raise ValueError(f"{f.name} must be > 0, got {value!r}")
        if f.name in nonnegative and value < 0.0:
            raise ValueError(f"{f.name} must be >= 0, got {value!r}")
        low = floors.get(f.name)
        if low is not None and value < low:  # under what odometry resolves: never met
            raise ValueError(f"{f.name} must be >= {low:g}, got {value!r}")
        high = bounds.get(f.name)
        if high is not None and abs(value) > high:  # beyond any robot: a typo
            bound = f">= {-high:g}" if value < 0 else f"<= {high:g}"
            raise ValueError(f"{f.name} must be {bound}, got {value!r}")


# --- 1. the course's algorithm ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CourseGoToParams:
    """Gains, limits and geometry for the course's Go To Pose (units of ``radius``/``track``)."""

    radius: float
    track: float
    k_v: float = 0.5
    k_w: float = 1.5
    max_linear: float = 0.3
    max_angular: float = 2.0
    position_tolerance: float = 0.02

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=("radius", "track", "k_v", "k_w", "max_linear", "max_angular"),
            at_least={"position_tolerance": MIN_POSITION_TOLERANCE},
        )
        # The bearing to the goal moves as d(alpha)/dt = k_v sin(alpha) - w, the distance as
        # -k_v d cos(alpha). With the goal abeam or behind, w is at most k_w pi/2 (step 3) or
        # max_angular; a k_v that reaches it holds alpha there and the robot circles the goal
        # for ever (k_v 2 against k_w 1.5, max_angular 2 orbited at 2.8 cm). Below it, any
        # bearing held is ahead of abeam: the robot spirals in.
        turn = min(self.k_w * HALF_PI, self.max_angular)
        if self.k_v >= turn:
            raise ValueError(
                f"k_v must be < min(k_w*pi/2, max_angular) = {turn:.6g}, or the robot circles "
                f"the goal: got k_v={self.k_v!r}, k_w={self.k_w!r}, "
                f"max_angular={self.max_angular!r}")


class GoToStep(NamedTuple):
    """Every intermediate quantity of one step of the course's Go To Pose."""

    alpha: float
    rotation: float
    v: float
    w: float
    w_left: float
    w_right: float
    distance: float
    reached: bool


def limit_rotation(rotation: float, limit: float = HALF_PI) -> float:
    """Course step 3, "limit rotations above pi/2": clamp |rotation| to ``limit``, keep the sign."""
    return max(-limit, min(limit, rotation))


def _saturate(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def go_to_pose_course(
    pose: Pose, goal_x: float, goal_y: float, params: CourseGoToParams
) -> GoToStep:
    """One step of the course's algorithm "Go To Pose" (see the module docstring)."""
    gx = require_finite("goal_x", goal_x)
    gy = require_finite("goal_y", goal_y)
    dx, dy = gx - pose.x, gy - pose.y
    distance = math.hypot(dx, dy)
    alpha = wrap_angle(math.atan2(dy, dx))  # 1. objective orientation (atan2 gives -pi too)
    rotation = limit_rotation(angle_diff(alpha, pose.theta))  # 2. and 3.
    reached = distance <= params.position_tolerance
    if reached:
        v = w = 0.0
    else:
        v = _saturate(params.k_v * distance, params.max_linear)  # 4.
        w = _saturate(params.k_w * rotation, params.max_angular)
    w_left, w_right = wheel_speeds(v, w, params.radius, params.track)  # 5.
    return GoToStep(alpha, rotation, v, w, w_left, w_right, distance, reached)


# --- 2. the polar-coordinates controller -----------------------------------------------------


@dataclass(frozen=True, slots=True)
class Goal:
    """A goal in the odom frame. ``theta`` None: reach the position only, any heading."""

    x: float
    y: float
    theta: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", require_finite("x", self.x))
        object.__setattr__(self, "y", require_finite("y", self.y))
        if self.theta is not None:
            object.__setattr__(self, "theta", wrap_angle(require_finite("theta", self.theta)))


MAX_GOAL_GAIN = 100.0
"""Bound of every go-to gain's magnitude (the course's method has the same)."""
POLAR_BOUNDS = {
    "k_rho": MAX_GOAL_GAIN, "k_alpha": MAX_GOAL_GAIN, "k_beta": MAX_GOAL_GAIN,
    "k_heading": MAX_GOAL_GAIN, "max_linear": MAX_LINEAR, "max_angular": MAX_ANGULAR,
    "position_tolerance": 1.0, "heading_tolerance": math.pi, "brake_linear": MAX_LIMIT,
    "brake_angular": MAX_LIMIT, "brake_lag": 10.0, "hysteresis": 10.0,
}
"""PolarGoToParams' upper bounds (m, rad, s, m/s^2, rad/s^2), as the course's parameters'."""


@dataclass(frozen=True, slots=True)
class PolarGoToParams:
    """Gains, limits and tolerances of ``go_to_pose``; validated here, and only here.

    Defaults: Siegwart's example gains (k_rho 3, k_beta -1.5) with k_alpha raised from 8 to 12
    (the robot faces the goal sooner: median time 1.32 -> 1.27x the bound on the bench's 20
    goals, still strongly stable), SI limits.
    ``k_heading``: gain of the final turn on the spot once the position is within tolerance.
    """

    k_rho: float = 3.0
    k_alpha: float = 12.0
    k_beta: float = -1.5
    k_heading: float = 2.0
    max_linear: float = 0.3
    max_angular: float = 2.0
    position_tolerance: float = 0.015  # odometry-side: the true error adds coasting and drift
    heading_tolerance: float = 0.05
    allow_reverse: bool = True
    brake_linear: float = 0.8  # m/s^2: the speed profile toward the goal (below the limiter's)
    brake_angular: float = 6.0  # rad/s^2: the final turn's profile
    brake_lag: float = 0.15  # s the robot goes on at its speed before it brakes (tick, PID)
    hysteresis: float = 1.0  # the turn on the spot ends beyond tolerance * (1 + this); within
    # it, a turn that drifted sideways is reached (see the module docstring)

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=("k_rho", "k_heading", "max_linear", "max_angular", "brake_linear",
                      "brake_angular"),
            nonnegative=("hysteresis", "brake_lag"),
            at_least={"position_tolerance": MIN_POSITION_TOLERANCE,
                      "heading_tolerance": MIN_HEADING_TOLERANCE},
            at_most=POLAR_BOUNDS,
        )
        if self.k_beta >= 0.0:
            raise ValueError(f"k_beta must be < 0 for stability, got {self.k_beta!r}")
        if self.k_alpha - self.k_rho <= 0.0:
            raise ValueError(
                f"k_alpha must be > k_rho for stability, got k_alpha={self.k_alpha!r}, "
                f"k_rho={self.k_rho!r}"
            )
        strong = self.k_alpha + 5.0 / 3.0 * self.k_beta - 2.0 / math.pi * self.k_rho
        if strong <= 0.0:
            raise ValueError(
                "k_alpha too small for strong stability: need k_alpha + 5/3*k_beta - 2/pi*k_rho "
                f"> 0, got {strong:.6g}"
            )
        if not isinstance(self.allow_reverse, bool):
            raise ValueError(f"allow_reverse must be a bool, got {self.allow_reverse!r}")


class GoToResult(NamedTuple):
    """One step of ``go_to_pose``.

    ``direction`` is +1 (forward) or -1 (backwards); feed it back to keep the direction chosen at
    the start of a goal. ``heading_error`` is wrap(theta_goal - theta), None without a goal theta.
    ``rho``, ``alpha``, ``beta`` are the polar coordinates in the chosen direction.
    ``turning``: in the final turn on the spot (feed it back, for the hysteresis).
    """

    reached: bool
    v: float
    w: float
    distance: float
    heading_error: float | None
    direction: int
    rho: float
    alpha: float
    beta: float
    turning: bool = False


def scale_to_limits(
    v: float, w: float, max_linear: float, max_angular: float
) -> tuple[float, float]:
    """Scale (v, w) by one factor so |v| <= max_linear and |w| <= max_angular (keeps w/v)."""
    scale = 1.0
    if abs(v) > max_linear:
        scale = max_linear / abs(v)
    if abs(w) * scale > max_angular:
        scale = max_angular / abs(w)
    if scale == 1.0:
        return v, w
    return max(-max_linear, min(max_linear, v * scale)), max(
        -max_angular, min(max_angular, w * scale)
    )


def braking_speed(distance: float, deceleration: float, lag: float) -> float:
    """The speed from which the robot stops within ``distance``: it goes on for ``lag`` s,
    then brakes at ``deceleration`` (distance = v * lag + v^2 / (2 * deceleration))."""
    a = deceleration
    return a * (math.sqrt(lag * lag + 2.0 * distance / a) - lag)


def go_to_pose(
    pose: Pose, goal: Goal, params: PolarGoToParams, direction: int | None = None,
    turning: bool = False,
) -> GoToResult:
    """One step of the polar go-to-pose law (see the module docstring).

    ``direction`` None picks forward or backwards from alpha at this step; pass the previous
    result's ``direction`` to keep it for the whole goal (Siegwart's choice at t = 0).
    Phases: within ``position_tolerance`` the robot turns on the spot toward the goal heading
    (w = k_heading * heading_error, v holding the position along the heading); ``reached``
    once the heading and the offset along it are within their tolerances (v = w = 0).
    """
    if direction not in (None, 1, -1):
        raise ValueError(f"direction must be None, 1 or -1, got {direction!r}")
    dx, dy = goal.x - pose.x, goal.y - pose.y
    rho = math.hypot(dx, dy)
    bearing = math.atan2(dy, dx)
    heading_error = None if goal.theta is None else angle_diff(goal.theta, pose.theta)

    alpha = angle_diff(bearing, pose.theta)
    if not params.allow_reverse:
        direction = 1
    elif direction is None:
        direction = 1 if -HALF_PI < alpha <= HALF_PI else -1
    if direction == -1:
        alpha = wrap_angle(alpha + math.pi)
    if goal.theta is None:
        beta = 0.0  # position only: the beta term is dropped
    else:
        # Driving backwards, the virtual robot's goal heading is theta_goal + pi as well.
        beta = wrap_angle(goal.theta - bearing + (0.0 if direction == 1 else math.pi))

    tol = params.position_tolerance
    if rho <= tol or (turning and rho <= tol * (1.0 + params.hysteresis)):
        heading_ok = heading_error is None or abs(heading_error) <= params.heading_tolerance
        # The turn on the spot holds the position along the heading (the robot arrives still
        # moving, and a pivot drifts): v from the goal's offset along the heading. Sideways
        # it can do nothing, so it is done when the two errors it controls are within
        # tolerance: a pivot that drifted sideways beyond the tolerance (within the band)
        # would otherwise stop with v = w = 0 short of "reached" for ever.
        along = dx * math.cos(pose.theta) + dy * math.sin(pose.theta)
        if heading_ok and abs(along) <= tol:
            return GoToResult(True, 0.0, 0.0, rho, heading_error, direction, rho, alpha, beta)
        v = math.copysign(min(params.k_rho * abs(along),
                              braking_speed(abs(along), params.brake_linear, params.brake_lag)),
                          along)
        w = 0.0
        if not heading_ok:
            assert heading_error is not None
            e = abs(heading_error)
            # aimed short: it still turns when reached, and coasts on (TURN_COAST)
            rate = max(params.k_heading * e, braking_speed(
                max(e - TURN_COAST, 0.0), params.brake_angular, params.brake_lag))
            w = math.copysign(min(rate, params.max_angular), heading_error)
        return GoToResult(False, v, w, rho, heading_error, direction, rho, alpha, beta, True)

    law_v = params.k_rho * rho
    speed = max(law_v, min(params.max_linear,
                           braking_speed(rho, params.brake_linear, params.brake_lag)))
    v = direction * speed
    w = (params.k_alpha * alpha + params.k_beta * beta) * (speed / law_v)  # same curvature
    v, w = scale_to_limits(v, w, params.max_linear, params.max_angular)
    return GoToResult(False, v, w, rho, heading_error, direction, rho, alpha, beta)


# --- 3. progress: a goal lives while it brings the robot closer --------------------------------


class GoalProgress(NamedTuple):
    """The goal's best so far: the least distance to it, the least |heading error| since that
    distance (None without a goal heading, as the law gives them), and since when either last
    improved (host monotonic s)."""

    distance: float
    heading_error: float | None
    since: float


def progress_step(
    progress: GoalProgress | None, distance: float, heading_error: float | None, now: float,
    min_distance: float, min_angle: float, timeout: float,
) -> tuple[GoalProgress, bool]:
    """The goal's progress after this tick's errors, and whether the goal has stalled: it
    came neither ``min_distance`` closer than its best distance nor ``min_angle`` closer than
    its best heading error for longer than ``timeout``. Coming that much closer is progress
    (ROS 2 Nav2's progress checker, measured toward the goal: a robot circling about a blocked
    wheel moves, but beats neither best for long). None starts it here."""
    heading = None if heading_error is None else abs(heading_error)
    if progress is None:
        return GoalProgress(distance, heading, now), False
    if distance <= progress.distance - min_distance:
        # closer: the heading's best starts again here, so the final turn counts
        return GoalProgress(distance, heading, now), False
    if (heading is not None and progress.heading_error is not None
            and heading <= progress.heading_error - min_angle):
        # the distance's best is kept: circling, the two errors take turns at improving
        return GoalProgress(progress.distance, heading, now), False
    return progress, now - progress.since > timeout
