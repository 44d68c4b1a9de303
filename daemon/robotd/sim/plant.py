"""Plant model of a differential-drive base: two geared DC motors with quadrature encoders.

Pure: state in, state out, time as a parameter (no clock, no I/O, no hidden RNG state).

Per wheel, the motor is the classic first-order speed model of a DC motor whose electrical time
constant is negligible next to its mechanical one::

    tau * d(omega)/dt = omega_target - omega
    omega_target      = gain * (supply / rated) * deadzone(pwm - load_pwm, deadband)

with ``pwm`` saturated at the driver's full duty (``max_pwm``), the load torque converted to the
PWM that would just hold it at stall (``max_pwm * load / stall_torque``), and a deadband that
models static friction: below it the motor does not turn. For a constant input the response is
integrated exactly (``omega`` and the wheel angle are closed-form over a step), so the step
size only matters for the pose, which is integrated as circular arcs every ``params.step``.

Signs: positive PWM drives that wheel forward, and the wheel angle (hence its encoder count)
increases when the wheel drives the robot forward, on both sides (the sign convention of
firmware/README.md).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import NamedTuple

from robotd import sim_ranges as ranges
from robotd.sim_ranges import MAX_NO_LOAD_SPEED, RangeError

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class MotorParams:
    """One geared DC motor + H-bridge, seen from the wheel shaft.

    Defaults: a JGA25-370 class 12 V gear motor, ~200 rpm no-load (see docs/sim.md).
    """

    gain: float = 0.0911  # rad/s of wheel speed per PWM unit above the deadband, at rated voltage
    time_constant: float = 0.07  # s, mechanical (speed) time constant with the wheel attached
    deadband: float = 25.0  # PWM units needed to overcome static friction
    max_pwm: float = 255.0  # full duty: the driver cannot apply more than the supply
    supply_voltage: float = 12.0  # V, battery
    rated_voltage: float = 12.0  # V, at which `gain` was measured
    stall_torque: float = 0.43  # N*m at the wheel at rated voltage (converts load torque to PWM)

    def __post_init__(self) -> None:
        for name in ("gain", "time_constant", "max_pwm", "supply_voltage", "rated_voltage",
                     "stall_torque"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise RangeError("MotorParams", name, f"must be a positive number, got {value!r}")
        for name, where in (("time_constant", ranges.TIME_CONSTANT), ("max_pwm", ranges.MAX_PWM),
                            ("rated_voltage", ranges.VOLTAGE),
                            ("stall_torque", ranges.STALL_TORQUE)):
            ranges.check("MotorParams", name, getattr(self, name), where)
        if not (math.isfinite(self.deadband) and 0 <= self.deadband < self.max_pwm):
            raise RangeError("MotorParams", "deadband",
                             f"must be in [0, {self.max_pwm:g}) PWM, got {self.deadband!r}")
        ratio = self.supply_voltage / self.rated_voltage
        if not ranges.SUPPLY_RATIO.contains(ratio):
            low, high = ranges.SUPPLY_RATIO.low, ranges.SUPPLY_RATIO.high
            raise RangeError(
                "MotorParams", "supply_voltage",
                f"must be in [{low * self.rated_voltage:g}, {high * self.rated_voltage:g}] V "
                f"({low:g} to {high:g} x the motor's rated {self.rated_voltage:g} V), "
                f"got {self.supply_voltage!r}")
        if not self.no_load_speed <= MAX_NO_LOAD_SPEED:
            raise RangeError(
                "MotorParams", "gain",
                f"gives a no-load wheel speed of {self.no_load_speed:g} rad/s (gain "
                f"{self.gain:g}), beyond {MAX_NO_LOAD_SPEED:g} rad/s (~9500 rpm)")

    @property
    def no_load_speed(self) -> float:
        """Steady-state wheel speed at full duty and no load, rad/s."""
        return (
            self.gain * (self.supply_voltage / self.rated_voltage) * (self.max_pwm - self.deadband)
        )


@dataclass(frozen=True)
class EncoderParams:
    """Quadrature encoder on the wheel: counts per wheel revolution, optional seeded noise."""

    # Counts per wheel rev as reported (firmware: x2 decoding); a gear ratio such as 34.014:1
    # makes it fractional. At least 1: a wheel with fewer counts a turn is no encoder.
    counts_per_rev: float = 374
    noise_std: float = 0.0  # std-dev of count noise per sample, in counts (0 = ideal encoder)
    seed: int = 0  # noise is a pure function of (seed, wheel, sample index)

    def __post_init__(self) -> None:
        ranges.check("EncoderParams", "counts_per_rev", self.counts_per_rev,
                     ranges.COUNTS_PER_REV)
        ranges.check("EncoderParams", "noise_std", self.noise_std, ranges.ENCODER_NOISE)


@dataclass(frozen=True)
class PlantParams:
    """The whole base: two motors, encoders, geometry and the pose integration step."""

    left: MotorParams = field(default_factory=MotorParams)
    right: MotorParams = field(default_factory=MotorParams)
    encoder: EncoderParams = field(default_factory=EncoderParams)  # both wheels', or the left's
    encoder_right: EncoderParams | None = None  # the right wheel's, when it differs
    radius: float = 0.033  # m, wheel radius (65-66 mm wheels)
    track: float = 0.16  # m, wheel-to-wheel distance b
    step: float = 0.001  # s, pose integration step
    # A real base's wheels differ (tyre wear, manufacturing): these override `radius` per side.
    radius_left: float | None = None
    radius_right: float | None = None

    def __post_init__(self) -> None:
        # The controller's own ranges for the geometry; a step outside these would take for
        # ever (1e-12 s: 2e10 steps a telemetry period) or integrate nothing of a turn.
        for name, where in (("radius", ranges.RADIUS), ("track", ranges.TRACK),
                            ("step", ranges.STEP), ("radius_left", ranges.RADIUS),
                            ("radius_right", ranges.RADIUS)):
            value = getattr(self, name)
            if value is not None or not name.startswith("radius_"):
                ranges.check("PlantParams", name, value, where)

    @property
    def encoders(self) -> tuple[EncoderParams, EncoderParams]:
        """(left, right) encoders."""
        return self.encoder, self.encoder if self.encoder_right is None else self.encoder_right

    @property
    def radii(self) -> tuple[float, float]:
        """(left, right) true wheel radii, m."""
        left = self.radius if self.radius_left is None else self.radius_left
        right = self.radius if self.radius_right is None else self.radius_right
        return left, right


class WheelState(NamedTuple):
    angle: float = 0.0  # rad, cumulative, positive = driving the robot forward
    speed: float = 0.0  # rad/s


class Pose(NamedTuple):
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0  # rad, wrapped to (-pi, pi]


class PlantInput(NamedTuple):
    """What acts on the plant, held constant over a `step` call."""

    pwm_left: float = 0.0
    pwm_right: float = 0.0
    load_left: float = 0.0  # N*m at the wheel, opposing forward drive (negative pushes forward)
    load_right: float = 0.0


class PlantState(NamedTuple):
    time: float = 0.0  # s, simulated
    left: WheelState = WheelState()
    right: WheelState = WheelState()
    pose: Pose = Pose()


def wrap_angle(theta: float) -> float:
    """Wrap to (-pi, pi]."""
    wrapped = math.atan2(math.sin(theta), math.cos(theta))
    return math.pi if wrapped == -math.pi else wrapped


def deadzone(u: float, width: float) -> float:
    """Zero inside (-width, width), shifted linear outside: static friction in PWM units."""
    if u > width:
        return u - width
    if u < -width:
        return u + width
    return 0.0


def target_speed(motor: MotorParams, pwm: float, load: float = 0.0) -> float:
    """Steady-state wheel speed (rad/s) for a held PWM and load torque."""
    applied = max(-motor.max_pwm, min(motor.max_pwm, pwm))  # supply saturation
    load_pwm = motor.max_pwm * load / motor.stall_torque
    drive = deadzone(applied - load_pwm, motor.deadband)
    return motor.gain * (motor.supply_voltage / motor.rated_voltage) * drive


def step_wheel(
    motor: MotorParams, wheel: WheelState, pwm: float, load: float, dt: float
) -> WheelState:
    """Exact first-order response over `dt` with a constant input."""
    target = target_speed(motor, pwm, load)
    decay = math.exp(-dt / motor.time_constant)
    speed = target + (wheel.speed - target) * decay
    # Integral of the exponential approach: exact wheel travel over the step.
    angle = wheel.angle + target * dt + (wheel.speed - target) * motor.time_constant * (1 - decay)
    return WheelState(angle=angle, speed=speed)


def integrate_arc(pose: Pose, d_left: float, d_right: float, track: float) -> Pose:
    """Exact pose change for wheel travels along a circular arc (straight if dtheta is tiny)."""
    d = 0.5 * (d_left + d_right)
    dtheta = (d_right - d_left) / track
    if abs(dtheta) < 1e-9:
        # Second-order expansion of the arc formula: exact to rounding for tiny turns.
        mid = pose.theta + 0.5 * dtheta
        dx, dy = d * math.cos(mid), d * math.sin(mid)
    else:
        radius = d / dtheta
        dx = radius * (math.sin(pose.theta + dtheta) - math.sin(pose.theta))
        dy = -radius * (math.cos(pose.theta + dtheta) - math.cos(pose.theta))
    return Pose(pose.x + dx, pose.y + dy, wrap_angle(pose.theta + dtheta))


def step(params: PlantParams, state: PlantState, inputs: PlantInput, dt: float) -> PlantState:
    """Advance the plant by `dt` seconds with `inputs` held; pose integrated every params.step."""
    if not (math.isfinite(dt) and dt >= 0):
        raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
    remaining = dt
    while remaining > 1e-12:
        h = min(params.step, remaining)
        state = _substep(params, state, inputs, h)
        remaining -= h
    return state._replace(time=state.time + dt)


def _substep(params: PlantParams, state: PlantState, inputs: PlantInput, h: float) -> PlantState:
    """Both wheels exactly over `h`, the pose as one arc of their travels (time unchanged)."""
    left = step_wheel(params.left, state.left, inputs.pwm_left, inputs.load_left, h)
    right = step_wheel(params.right, state.right, inputs.pwm_right, inputs.load_right, h)
    r_left, r_right = params.radii
    pose = integrate_arc(state.pose, (left.angle - state.left.angle) * r_left,
                         (right.angle - state.right.angle) * r_right, params.track)
    return state._replace(left=left, right=right, pose=pose)


def one_arc(params: PlantParams, state: PlantState, inputs: PlantInput) -> bool:
    """The path under `inputs` held is one circular arc from `state` on, for any time: both
    wheels at their steady speeds (constant speeds: a circle), or both coasting to rest with
    the same time constant (the speeds keep their ratio: the same circle, slowing down)."""
    targets = (target_speed(params.left, inputs.pwm_left, inputs.load_left),
               target_speed(params.right, inputs.pwm_right, inputs.load_right))
    wheels = (state.left.speed, state.right.speed)
    if all(abs(w - t) <= 1e-9 for w, t in zip(wheels, targets, strict=True)):
        return True
    return targets == (0.0, 0.0) and params.left.time_constant == params.right.time_constant


def step_long(params: PlantParams, state: PlantState, inputs: PlantInput,
              dt: float) -> PlantState:
    """`step` over `dt`, in one closed-form step when the path is :func:`one_arc` (exact at
    any `dt`: an hour of a stopped base costs one step, not 3.6 million)."""
    if not one_arc(params, state, inputs):
        return step(params, state, inputs, dt)
    if not (math.isfinite(dt) and dt >= 0):
        raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
    return _substep(params, state, inputs, dt)._replace(time=state.time + dt)


def encoder_count(encoder: EncoderParams, angle: float, wheel: int = 0, sample: int = 0) -> int:
    """Cumulative count for a wheel angle: quantised (floor) edges, optional seeded jitter.

    `wheel` (0 left, 1 right) and `sample` index select the noise draw so that noise is
    repeatable and the function stays pure.
    """
    exact = angle * encoder.counts_per_rev / TWO_PI
    if encoder.noise_std > 0:
        # A str seed is hashed the same in every process (no numpy: the simulator starts fast).
        exact += random.Random(f"{encoder.seed}:{wheel}:{sample}").gauss(0.0, encoder.noise_std)
    return math.floor(exact + 1e-9)  # tolerance: an angle exactly on an edge counts the edge


def encoder_counts(params: PlantParams, state: PlantState, sample: int = 0) -> tuple[int, int]:
    """(left, right) cumulative counts of the ideal (or noisy) encoders for `state`."""
    left, right = params.encoders
    return (
        encoder_count(left, state.left.angle, 0, sample),
        encoder_count(right, state.right.angle, 1, sample),
    )
