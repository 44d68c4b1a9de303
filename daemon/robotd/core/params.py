"""The controller's parameters, validated in one place (pydantic v2, so config.py embeds them).

Every error names the field (pydantic's dotted location); NaN and inf are rejected. The
limiter and go-to-pose parameters are the core's own dataclasses (``limits.SpeedLimiter``,
``goto.PolarGoToParams``), validated by their ``__post_init__`` when pydantic builds them.

Defaults: the simulated base of ``robotd.sim.plant`` (JGA25-370 class gear motors, 66 mm
wheels, 374 counts per wheel revolution, 16 cm track), SI units.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from robotd.core.goto import (
    MAX_GOAL_GAIN,
    MIN_POSITION_TOLERANCE,
    CourseGoToParams,
    PolarGoToParams,
)
from robotd.core.limits import MAX_ANGULAR, MAX_LINEAR, BodyLimiter, SpeedLimiter
from robotd.core.odometry import Method
from robotd.core.pid import AntiWindup, PidParams

_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

MAX_PWM = 255
"""The firmware's (and the simulator's) clamp of a MotorCommand (``protocol.PWM_LIMIT``): a
larger pwm_max would let the PID wind up behind a clamp it does not know of, with /wheels
showing PWM the motor never got."""
MAX_WHEEL_SPEED = 1000.0
"""rad/s: bound of ``max_wheel_speed`` (~10,000 rpm), and of a measured wheel speed during an
experiment (a tune or the wiring check, whose targets and PWM the limits do not bound)."""
GLITCH_MARGIN = 3.0
"""A measured wheel speed beyond this many times the fastest the limits command, and beyond
this many times the speed the wheels measured before, is a glitch."""
PUSHED_SPEED = 2.0
"""m/s: a robot pushed by hand or rolling downhill; a wheel measured this fast is no glitch."""
MAX_GOAL_COORDINATE = 1e6
"""m: bound of a goal's x and y in the core (the bus takes goals within 1000 m of the pose)."""


WIRING_KEYS = ("invert_left", "invert_right", "invert_motor_left", "invert_motor_right",
               "invert_encoder_left", "invert_encoder_right", "swap_motors", "swap_encoders")
"""The geometry's keys that say which channel and sign a wheel's count and PWM are."""


class Geometry(BaseModel):
    """Wheels and encoders. Counts must increase when the wheel drives the robot forward;
    ``invert_*`` flips one side's count sign and its PWM sign together (mirrored mounting).

    The wiring keys say how the MCU's channels are wired (``robotctl check`` finds them):
    ``swap_encoders`` reads channel 0's count as the right wheel's, then ``invert_encoder_*``
    flips that wheel's count; ``invert_motor_*`` flips that wheel's PWM, then ``swap_motors``
    sends the left wheel's PWM on channel 1.

    ``radius_factor_*`` (``robotctl calibrate``) scale one wheel's radius: the odometry counts
    that wheel's travel with ``radius * factor``, and its speed loop runs on the equivalent
    speed at ``radius`` (``measured`` is that), so one nominal radius serves the kinematics."""

    model_config = _STRICT

    radius: float = Field(default=0.033, gt=0, le=1.0, description="wheel radius r, m")
    track: float = Field(default=0.16, gt=0, le=5.0, description="wheel-to-wheel distance b, m")
    counts_per_rev_left: float = Field(default=374, ge=1, le=1e6,
                                       description="C of the left wheel")
    counts_per_rev_right: float = Field(default=374, ge=1, le=1e6,
                                        description="C of the right wheel")
    radius_factor_left: float = Field(default=1.0, ge=0.8, le=1.2, description="x radius, left")
    radius_factor_right: float = Field(default=1.0, ge=0.8, le=1.2, description="x radius, right")
    invert_left: bool = False
    invert_right: bool = False
    invert_motor_left: bool = False
    invert_motor_right: bool = False
    invert_encoder_left: bool = False
    invert_encoder_right: bool = False
    swap_motors: bool = False
    swap_encoders: bool = False
    odometry_method: Method = "exact"

    def odometry_counts_per_rev(self) -> tuple[float, float]:
        """(left, right) counts per revolution of a wheel of ``radius``, what the odometry
        counts with: a wheel of radius * f travels as far per count as one of radius with
        C / f counts."""
        return (self.counts_per_rev_left / self.radius_factor_left,
                self.counts_per_rev_right / self.radius_factor_right)

    def travel_per_count(self) -> float:
        """m one encoder count moves a wheel, the larger of the two: what the odometry resolves."""
        return 2 * math.pi * self.radius / min(self.odometry_counts_per_rev())

    def wiring(self) -> dict[str, bool]:
        """The wiring keys (``robotctl check`` finds them), by name."""
        return {k: bool(getattr(self, k)) for k in WIRING_KEYS}

    def wheel_counts(self, channel_0: int, channel_1: int) -> tuple[int, int]:
        """(left, right) counts, forward positive, from the MCU's two count channels."""
        left, right = (channel_1, channel_0) if self.swap_encoders else (channel_0, channel_1)
        if self.invert_left != self.invert_encoder_left:
            left = _int32(-left)
        if self.invert_right != self.invert_encoder_right:
            right = _int32(-right)
        return left, right

    def channel_pwm(self, left: int, right: int) -> tuple[int, int]:
        """The MCU's (channel 0, channel 1) PWM for the wheels' (left, right) PWM."""
        if self.invert_left != self.invert_motor_left:
            left = -left
        if self.invert_right != self.invert_motor_right:
            right = -right
        return (right, left) if self.swap_motors else (left, right)


def _largest(low: float | None, high: float | None) -> float | None:
    return None if low is None or high is None else max(abs(low), abs(high))


def _int32(x: int) -> int:
    return (x + (1 << 31)) % (1 << 32) - (1 << 31)


def default_wheel_pid() -> PidParams:
    """PI + feedforward on wheel speed (rad/s -> PWM), tuned on the simulated motor.

    ff_velocity ~ 1/motor gain (PWM per rad/s), ff_static ~ the deadband; PID output limits
    are set to +-pwm_max by the controller when left unset here.
    """
    return PidParams(
        kp=6.0,
        ki=40.0,
        kd=0.0,
        anti_windup=AntiWindup.BACK_CALCULATION,
        ff_static=25.0,
        ff_velocity=11.0,
        # the simulated motor's time constant: the loop follows the wheel's own response to
        # a target ramp instead of winding up and overshooting it (19 % at a goal's start)
        reference_tau=0.07,
    )


class CourseGoalParams(BaseModel):
    """The course's Go To Pose gains (``goto.go_to_pose_course``); geometry comes from above."""

    model_config = _STRICT

    k_v: float = Field(default=0.5, gt=0, le=MAX_GOAL_GAIN)
    k_w: float = Field(default=1.5, gt=0, le=MAX_GOAL_GAIN)
    max_linear: float = Field(default=0.3, gt=0, le=MAX_LINEAR)
    max_angular: float = Field(default=2.0, gt=0, le=MAX_ANGULAR)
    position_tolerance: float = Field(default=0.02, ge=MIN_POSITION_TOLERANCE, le=1.0)


class GoalParams(BaseModel):
    """Which go-to-pose law drives goals, and its parameters."""

    model_config = _STRICT

    method: Literal["polar", "course"] = "polar"
    """"polar": reaches the goal heading too; "course": the course's algorithm (position)."""
    polar: PolarGoToParams = PolarGoToParams()
    course: CourseGoalParams = CourseGoalParams()
    progress_timeout: float = Field(default=10.0, gt=0, le=600.0)
    """s: a goal is aborted ("no progress") once it has come neither ``progress_distance``
    closer to the goal nor ``progress_angle`` closer to its heading for this long, so a blocked
    wheel or a stalled motor does not take the goal's PWM for ever (a cmd_vel has its
    deadman; see ``goto.progress_step``)."""
    progress_distance: float = Field(default=0.02, gt=0, le=1.0)
    """m closer than its best so far a goal must come within ``progress_timeout``."""
    progress_angle: float = Field(default=0.1, gt=0, le=3.14)
    """rad closer to its heading than its best so far (or ``progress_distance`` closer)."""


def default_limits() -> BodyLimiter:
    return BodyLimiter(
        linear=SpeedLimiter(max_velocity=0.5, max_acceleration=1.0),
        angular=SpeedLimiter(max_velocity=4.0, max_acceleration=8.0),
    )


_WHEEL_PID_DEFAULTS = default_wheel_pid().model_dump(mode="json", exclude_defaults=True)
_LIMIT_DEFAULTS = {
    axis: {k: v for k, v in dataclasses.asdict(getattr(default_limits(), axis)).items()
           if v is not None}
    for axis in ("linear", "angular")
}


class ControllerParams(BaseModel):
    """Everything one control tick depends on. Changing it at a tick keeps the PID integrals
    and compensates a Kp change (bumpless); a feedforward or Kd change acts at once."""

    model_config = _STRICT

    geometry: Geometry = Geometry()
    pid_left: PidParams = Field(default_factory=default_wheel_pid)
    pid_right: PidParams = Field(default_factory=default_wheel_pid)
    limits: BodyLimiter = Field(default_factory=default_limits)
    """ROS-2-style limits on the body command (v m/s, w rad/s), applied to every command."""
    goal: GoalParams = GoalParams()
    period: float = Field(default=0.1, ge=0.001, le=1.0, description="nominal tick period T, s")
    cmd_timeout: float = Field(default=0.5, gt=0, le=5.0, description="cmd_vel deadman, s")
    tune_deadman: float = Field(
        default=1.0, ge=0.5, le=10.0,
        description="a running experiment is aborted this long after its client's last "
        "keep-alive (tune/alive), s: the experiment's deadman (robotctl sends one every "
        "0.2 s)",
    )
    telemetry_timeout: float = Field(
        default=0.3, gt=0, le=10.0,
        description="no fresh telemetry for this long: treated as link down",
    )
    pwm_max: int = Field(
        default=255, gt=0, le=MAX_PWM,
        description="largest |PWM| commanded; below 255 for a motor run under its supply",
    )
    max_wheel_speed: float | None = Field(
        default=None, gt=0, le=MAX_WHEEL_SPEED,
        description="rad/s; wheel targets are scaled together to respect it",
    )
    standstill_speed: float = Field(
        default=0.0, ge=0, le=10.0,
        description="|measured| <= this with target 0: PWM 0, PID reset",
    )

    @model_validator(mode="before")
    @classmethod
    def _section_defaults(cls, data: Any) -> Any:
        """A section given in part keeps the documented defaults of the keys it leaves out.

        These three sections' defaults are not their classes' (a bare PidParams has no gains,
        a bare SpeedLimiter no limits): ``[controller.pid_left] kp = 8`` alone had set ki and
        the feedforward to 0, and ``[controller.limits.linear] max_velocity = 0.3`` alone had
        lifted every acceleration limit and the whole angular axis."""
        if not isinstance(data, Mapping):
            return data
        out = dict(data)
        for name in ("pid_left", "pid_right"):
            if isinstance(out.get(name), Mapping):
                out[name] = {**_WHEEL_PID_DEFAULTS, **out[name]}
        limits = out.get("limits")
        if isinstance(limits, Mapping):
            merged = dict(limits)
            for axis, given in _LIMIT_DEFAULTS.items():
                value = limits.get(axis, {})
                merged[axis] = {**given, **value} if isinstance(value, Mapping) else value
            out["limits"] = merged
        return out

    @model_validator(mode="after")
    def _course_goto_is_valid(self) -> Self:
        """The course's gains as its law checks them (``CourseGoToParams``), at load and at a
        live change: built only at a goal, a k_v above k_w had passed until then."""
        try:
            self.course_goto()
        except ValueError as exc:
            raise ValueError(f"goal.course: {exc}") from None
        return self

    @model_validator(mode="after")
    def _tolerances_the_odometry_resolves(self) -> Self:
        """A goal's tolerances no finer than one encoder count: a 1 mrad heading tolerance
        (a count turns the default robot 3.5 mrad) hunted about the heading at PWM +-25 until
        the progress check aborted the goal."""
        g, polar = self.geometry, self.goal.polar
        travel = g.travel_per_count()
        turn = travel / g.track
        if polar.heading_tolerance < turn:
            raise ValueError(
                f"goal.polar.heading_tolerance ({polar.heading_tolerance:g} rad) is finer than "
                f"one encoder count turns the robot ({turn:.3g} rad): it is never met")
        for name, tolerance in (("polar", polar.position_tolerance),
                                ("course", self.goal.course.position_tolerance)):
            if tolerance < travel:
                raise ValueError(
                    f"goal.{name}.position_tolerance ({tolerance:g} m) is finer than one "
                    f"encoder count moves a wheel ({travel:.3g} m): it is never met")
        return self

    @model_validator(mode="after")
    def _pid_limits_fit_pwm(self) -> Self:
        for name in ("pid_left", "pid_right"):
            pid: PidParams = getattr(self, name)
            lo, hi = pid.output_min, pid.output_max
            if lo is not None and lo >= self.pwm_max:
                raise ValueError(f"{name}.output_min ({lo:g}) must be < pwm_max "
                                 f"({self.pwm_max})")
            if hi is not None and hi <= -self.pwm_max:
                raise ValueError(f"{name}.output_max ({hi:g}) must be > -pwm_max "
                                 f"({-self.pwm_max})")
        return self

    def glitch_wheel_speed(self) -> float:
        """rad/s: a measured wheel speed beyond this is no measurement (a count jump, samples
        microseconds apart) outside an experiment: GLITCH_MARGIN times the fastest wheel speed
        the limits command, or a wheel at PUSHED_SPEED if faster, and MAX_WHEEL_SPEED at
        most. A count 3000 too high read as 484 rad/s on 21 rad/s wheels, and swung the
        robot 50 degrees at full PWM."""
        g = self.geometry
        fastest = self.max_wheel_speed
        if fastest is None:
            linear, angular = self.limits.linear.resolved, self.limits.angular.resolved
            v = _largest(linear.min_velocity, linear.max_velocity)
            w = _largest(angular.min_velocity, angular.max_velocity)
            if v is None or w is None:  # no limit on an axis: any speed can be commanded
                return MAX_WHEEL_SPEED
            fastest = (v + w * g.track / 2) / (g.radius * min(g.radius_factor_left,
                                                              g.radius_factor_right))
        pushed = PUSHED_SPEED / g.radius
        return min(MAX_WHEEL_SPEED, max(GLITCH_MARGIN * fastest, pushed))

    def wheel_pid(self, side: Literal["left", "right"]) -> PidParams:
        """That wheel's PID with output limits defaulted to, and kept within, +-pwm_max."""
        pid = self.pid_left if side == "left" else self.pid_right
        lo = -float(self.pwm_max) if pid.output_min is None else max(pid.output_min, -self.pwm_max)
        hi = float(self.pwm_max) if pid.output_max is None else min(pid.output_max, self.pwm_max)
        return pid.model_copy(update={"output_min": lo, "output_max": hi})

    def course_goto(self) -> CourseGoToParams:
        c = self.goal.course
        return CourseGoToParams(
            radius=self.geometry.radius,
            track=self.geometry.track,
            k_v=c.k_v,
            k_w=c.k_w,
            max_linear=c.max_linear,
            max_angular=c.max_angular,
            position_tolerance=c.position_tolerance,
        )
