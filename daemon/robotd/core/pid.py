"""The course's discrete PID, plus output limits, anti-windup, a filtered D term and feedforward.

The course (step 5-8 of "Application in the control of the differential robotic system")::

    eP[i+1] = setpoint - measured
    eD[i+1] = eP[i+1] - eP[i]
    eI[i+1] = eI[i] + eP[i+1]
    G[i+1]  = Kp*eP[i+1] + Ki*eI[i+1]*dt + Kd*eD[i+1]/dt

With the default :class:`PidParams` (derivative on error, no filter, no limits, no feedforward)
:meth:`Pid.step` is exactly that. The one change of form: the integral is kept in output units
(``I += Ki*eP*dt``), which equals ``Ki*eI*dt`` at constant dt, and makes a change of Ki bumpless
(the accumulated integral contribution stays, only future accumulation uses the new gain).

Like ``simple-pid``: one small class, the P, I, D (and FF) terms exposed for plotting; unlike it,
time is a parameter (``dt``), never read from a clock.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import NamedTuple, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from robotd.core.angles import require_finite

MAX_GAIN = 1e4
"""Bound of every gain: a wheel's PWM is +-255 for errors of a few rad/s, so a gain beyond this
is a typo (and 1e308 would overflow the arithmetic)."""
MAX_OUTPUT = 1e6
"""Bound of output limits and static feedforward, in output units."""
MAX_TIME = 1e3
"""Bound of time constants, s."""


class AntiWindup(StrEnum):
    """What the integrator does while the output is saturated."""

    NONE = "none"
    """Integrate regardless (the course; the integral winds up while saturated)."""
    CLAMPING = "clamping"
    """Conditional integration: skip the increment that would push further into saturation."""
    BACK_CALCULATION = "back_calculation"
    """Bleed the integral by (saturated - unsaturated) * dt / Tt each step."""


class DerivativeOn(StrEnum):
    """Signal the D term differentiates."""

    ERROR = "error"
    """d(eP)/dt, the course's eD/dt; a setpoint step gives a derivative kick."""
    MEASUREMENT = "measurement"
    """-d(measured)/dt: same response to the plant, no kick on setpoint steps."""


class PidParams(BaseModel):
    """Validated PID parameters (one place; the error names the field; NaN/inf rejected)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # Gains are >= 0: a wheel is direct-acting (more PWM, more speed), so a negative gain
    # would drive it away from its target; refusing it keeps a typo off the motors.
    kp: float = Field(default=0.0, ge=0, le=MAX_GAIN)
    """Proportional gain Kp (output units per error unit)."""
    ki: float = Field(default=0.0, ge=0, le=MAX_GAIN)
    """Integral gain Ki (output per error*second), parallel form: Ki = Kp/Ti."""
    kd: float = Field(default=0.0, ge=0, le=MAX_GAIN)
    """Derivative gain Kd (output per error/second), parallel form: Kd = Kp*Td."""
    output_min: float | None = Field(default=None, ge=-MAX_OUTPUT, le=MAX_OUTPUT)
    """Lower output limit; None = unlimited (the course)."""
    output_max: float | None = Field(default=None, ge=-MAX_OUTPUT, le=MAX_OUTPUT)
    """Upper output limit; None = unlimited (the course)."""
    anti_windup: AntiWindup = AntiWindup.NONE
    """Integrator behaviour under saturation; only matters with output limits."""
    tracking_time: float | None = Field(default=None, gt=0, le=MAX_TIME)
    """Back-calculation tracking time Tt in s. None: Tt = sqrt(Ti*Td) with D, Ti without
    (Astrom-Hagglund's rule of thumb), dt for a pure I controller."""
    derivative_on: DerivativeOn = DerivativeOn.ERROR
    """Differentiate the error (the course) or the measurement (no setpoint kick)."""
    derivative_filter_tau: float = Field(default=0.0, ge=0, le=MAX_TIME)
    """Time constant in s of a first-order low-pass on the D term; 0 = unfiltered (the course)."""
    derivative_filter_n: float | None = Field(default=None, gt=0, le=MAX_GAIN)
    """Alternative to tau: the textbook N, tau = Td/N = Kd/(Kp*N). Needs Kp > 0."""
    reference_tau: float = Field(default=0.0, ge=0, le=MAX_TIME)
    """Time constant in s of the reference model; 0 = none (the course). With it, P, I and D act
    on the speed a first-order wheel of this time constant would show, measured as the mean
    over each period, under the setpoint held since the previous step, minus the measurement,
    instead of on the bare setpoint: the feedforward makes the step and the loop corrects only
    what the wheel does differently, so a step does not kick Kp*step and overshoot. Set it to
    the wheel's time constant (what `robotctl tune` fits)."""
    ff_static: float = Field(default=0.0, ge=-MAX_OUTPUT, le=MAX_OUTPUT)
    """Static-friction feedforward: adds sign(setpoint)*ff_static (0 when setpoint is 0)."""
    ff_velocity: float = Field(default=0.0, ge=-MAX_GAIN, le=MAX_GAIN)
    """Velocity feedforward: adds ff_velocity*setpoint."""

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (
            self.output_min is not None
            and self.output_max is not None
            and self.output_min >= self.output_max
        ):
            raise ValueError(
                f"output_min ({self.output_min}) must be < output_max ({self.output_max})"
            )
        if self.derivative_filter_n is not None:
            if self.derivative_filter_tau != 0.0:
                raise ValueError("give derivative_filter_tau or derivative_filter_n, not both")
            if self.kp <= 0:
                raise ValueError("derivative_filter_n needs kp > 0 (tau = kd/(kp*N))")
        return self

    @property
    def filter_tau(self) -> float:
        """The D low-pass time constant in s actually used (0 = no filter)."""
        if self.derivative_filter_n is not None:
            return abs(self.kd) / (self.kp * self.derivative_filter_n)
        return self.derivative_filter_tau

    def clamp(self, value: float) -> float:
        """Value limited to [output_min, output_max]."""
        if self.output_max is not None and value > self.output_max:
            return self.output_max
        if self.output_min is not None and value < self.output_min:
            return self.output_min
        return value


class PidOutput(NamedTuple):
    """One step's result: the output and the terms it is the (clamped) sum of."""

    output: float
    p: float
    i: float
    d: float
    ff: float
    saturated: bool
    """True when the limits changed p + i + d + ff."""
    error: float


class PidState(NamedTuple):
    """Everything a :class:`Pid` remembers between steps (for logging and exact replay)."""

    integral: float = 0.0
    """The I term, in output units: sum of Ki*eP*dt (+ back-calculation corrections)."""
    prev_error: float = 0.0
    """eP of the previous step; 0 initially, as the course's eP[0]."""
    prev_measured: float | None = None
    """Measurement of the previous step; None until the first step (no kick on step one)."""
    d_filtered: float | None = None
    """Low-passed D term of the previous step; None until the first filtered step."""
    model_speed: float | None = None
    """Reference model: the modelled speed at the previous step (None until the first)."""
    model_setpoint: float | None = None
    """Reference model: the setpoint of the previous step, held since then."""

    def to_dict(self) -> dict[str, float | None]:
        return self._asdict()


def _sign(x: float) -> float:
    return (x > 0) - (x < 0)


class Pid:
    """One PID loop. ``step(setpoint, measured, dt)`` once per control period."""

    def __init__(self, params: PidParams | None = None, state: PidState | None = None) -> None:
        self._params = params if params is not None else PidParams()
        self._state = state if state is not None else PidState()

    @property
    def params(self) -> PidParams:
        return self._params

    @property
    def state(self) -> PidState:
        return self._state

    def reset(self) -> None:
        """Forget the integral and the derivative history (as a fresh controller)."""
        self._state = PidState()

    def set_params(self, params: PidParams) -> None:
        """Change gains/limits bumplessly.

        The integral is stored in output units, so a new Ki keeps the accumulated I
        contribution (no jump); only later accumulation uses the new Ki. A Kp change is
        also made bumpless when the new Ki is non-zero, by moving (Kp_old - Kp_new)*eP into
        the integral, which then bleeds out through normal integration. With Ki = 0 the
        integral is frozen, so nothing is moved into it (it would be a permanent offset).
        """
        old, st = self._params, self._state
        integral = st.integral
        if params.ki != 0.0 and params.kp != old.kp:
            integral += (old.kp - params.kp) * st.prev_error
        self._params = params
        self._state = st._replace(integral=integral)

    def _tracking_time(self, dt: float) -> float:
        pr = self._params
        if pr.tracking_time is not None:
            return pr.tracking_time
        if pr.kp > 0 and pr.ki > 0:
            ti = pr.kp / pr.ki
            td = pr.kd / pr.kp
            tt = math.sqrt(ti * td) if td > 0 else ti
            if tt > 0:  # sqrt of a subnormal product underflows to 0
                return tt
        return dt

    def step(self, setpoint: float, measured: float, dt: float) -> PidOutput:
        """Advance one period of ``dt`` seconds and return the new output with its terms.

        Raises ValueError (naming the argument) for dt <= 0 or non-finite inputs; the state
        is left unchanged then.
        """
        setpoint = require_finite("setpoint", setpoint)
        measured = require_finite("measured", measured)
        dt = require_finite("dt", dt)
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        pr, st = self._params, self._state

        target, model_speed = setpoint, None
        if pr.reference_tau > 0:
            x0 = measured if st.model_speed is None else st.model_speed
            held = x0 if st.model_setpoint is None else st.model_setpoint
            decay = math.exp(-dt / pr.reference_tau)
            # Mean over the last period of a first-order response from x0 towards `held`.
            target = held - (held - x0) * (pr.reference_tau / dt) * (1.0 - decay)
            model_speed = held + (x0 - held) * decay
        error = target - measured  # eP
        p = pr.kp * error

        if pr.derivative_on is DerivativeOn.ERROR:
            d_raw = pr.kd * (error - st.prev_error) / dt  # Kd*eD/dt
        else:
            prev_m = measured if st.prev_measured is None else st.prev_measured
            d_raw = -pr.kd * (measured - prev_m) / dt
        tau = pr.filter_tau
        if tau > 0:
            alpha = tau / (tau + dt)  # backward-Euler first-order low-pass
            # From rest after a reset: seeded with the first raw derivative, the filter had
            # passed a start's kick (on error) whole and then held it, ~11x its sum at tau 1 s.
            held = 0.0 if st.d_filtered is None else st.d_filtered
            d = alpha * held + (1.0 - alpha) * d_raw
        else:
            d = d_raw

        ff = pr.ff_static * _sign(setpoint) + pr.ff_velocity * setpoint

        increment = pr.ki * error * dt
        integral = st.integral + increment
        unsat = p + integral + d + ff
        output = pr.clamp(unsat)
        saturated = output != unsat

        # Conditional integration: drop the increment if it pushes further into the limit.
        if (
            saturated
            and pr.anti_windup is AntiWindup.CLAMPING
            and _sign(increment) == _sign(unsat - output)
        ):
            integral = st.integral
            unsat = p + integral + d + ff
            output = pr.clamp(unsat)
            saturated = output != unsat
        i_term = integral  # the I contribution to this step's output
        isfinite = math.isfinite
        if not (isfinite(p) and isfinite(d) and isfinite(integral) and isfinite(unsat)):
            # Finite inputs can still overflow (1e308 - -1e308): refuse the step, keep the
            # state, so nothing non-finite is ever remembered.
            raise ValueError(
                f"PID overflow: setpoint {setpoint!r}, measured {measured!r} give p={p!r} "
                f"i={integral!r} d={d!r}"
            )
        # With Ki = 0 the integral never bleeds off: a correction would be a permanent offset.
        if saturated and pr.anti_windup is AntiWindup.BACK_CALCULATION and pr.ki > 0:
            # The correction shapes the next steps; min(1, .) keeps it from overshooting.
            gain = min(1.0, dt / self._tracking_time(dt))
            integral += gain * (output - unsat)

        self._state = PidState(
            integral=integral,
            prev_error=error,
            prev_measured=measured,
            d_filtered=d if tau > 0 else None,
            model_speed=model_speed,
            model_setpoint=setpoint if model_speed is not None else None,
        )
        return PidOutput(output=output, p=p, i=i_term, d=d, ff=ff, saturated=saturated, error=error)
