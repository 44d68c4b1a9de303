"""Velocity / acceleration / jerk limits on (v, w), as ROS 2 diff_drive_controller does them.

Same parameter names and semantics as diff_drive_controller's ``SpeedLimiter`` (a thin wrapper
over control_toolbox ``RateLimiter``; ros2_controllers ``diff_drive_controller_parameter.yaml``
and control_toolbox ``rate_limiter.hpp``, read 2026):

- ``min_velocity`` <= 0 <= ``max_velocity``: the value is clamped to [min, max].
- ``max_acceleration`` >= 0: largest increase of v per second while moving forward (v0 > 0) or
  from standstill (v0 == 0).
- ``max_deceleration`` <= 0: largest decrease per second while moving forward (v0 > 0).
- ``max_acceleration_reverse`` <= 0: largest decrease per second while moving backwards (v0 < 0)
  or from standstill, i.e. speeding up in reverse.
- ``max_deceleration_reverse`` >= 0: largest increase per second while moving backwards (v0 < 0).
- ``min_jerk`` <= 0 <= ``max_jerk``: bounds on the change of the per-step velocity increment,
  (v - v0) - (v0 - v1) in [min_jerk dt^2, max_jerk dt^2], applied ONLY when the increment grows in
  magnitude ((dv - dv0) * dv > 0), as control_toolbox does since its issue #240 (limiting the jerk
  while easing off made closed loops oscillate).
- Older API (ROS 1, early ROS 2): ``min_acceleration`` (<= 0) with ``max_acceleration``: dv in
  [min_acceleration dt, max_acceleration dt] whatever the sign of v0. It fills
  ``max_deceleration`` = ``max_acceleration_reverse`` = min_acceleration and
  ``max_deceleration_reverse`` = max_acceleration (other values of those beside it are an
  error).

Unset (None or NaN) means unlimited; an unset ``min_*`` defaults to ``-max_*``; an unset
``max_acceleration`` disables every acceleration limit, as in ROS. Defaults of the
asymmetric acceleration limits: ``max_acceleration_reverse`` = -max_acceleration,
``max_deceleration`` = ``max_acceleration_reverse``, ``max_deceleration_reverse`` =
-max_deceleration (the documented diff_drive_controller behaviour; control_toolbox rolling's code
uses +max_acceleration for the last one; the two differ only when max_deceleration alone is set).
The order is ROS's: jerk, then acceleration, then velocity; v0 is the previous command and v1 the
one before it. The velocity clamp is last, so it always holds; a later stage can undo an earlier
one (e.g. the jerk limit when the acceleration limit cuts in), exactly as in ROS.

Inputs must be finite (ValueError naming the argument otherwise: NaN never propagates), and
dt > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

from robotd.core.angles import require_finite

__all__ = ["BodyLimiter", "BodyLimiterState", "SpeedBounds", "SpeedLimiter"]


def _unset(value: float | None) -> bool:
    return value is None or math.isnan(value)


def _clamp(value: float, low: float | None, high: float | None) -> float:
    if low is not None and value < low:
        return low
    if high is not None and value > high:
        return high
    return value


MAX_LIMIT = 1e4
"""Bound of every finite limit (m/s, rad/s and their derivatives): beyond it, a typo."""
MAX_LINEAR = 10.0
"""m/s: bound of every linear speed setting and command (far beyond a small robot)."""
MAX_ANGULAR = 100.0
"""rad/s: bound of every angular speed setting and command."""


_NAMES = (
    "min_velocity",
    "max_velocity",
    "max_acceleration",
    "max_deceleration",
    "max_acceleration_reverse",
    "max_deceleration_reverse",
    "min_jerk",
    "max_jerk",
    "min_acceleration",
)


class SpeedBounds(NamedTuple):
    """One axis's limits as ``SpeedLimiter.limit`` applies them: every default filled in."""

    min_velocity: float | None
    max_velocity: float | None
    max_acceleration: float | None
    max_deceleration: float | None
    max_acceleration_reverse: float | None
    max_deceleration_reverse: float | None
    min_jerk: float | None
    max_jerk: float | None


@dataclass(frozen=True)
class SpeedLimiter:
    """Limits for one axis (linear m/s or angular rad/s); pure: ``limit`` returns the value.

    The fields keep what was given (None: unset), so a settings dump reads back as it was
    written and a change of ``max_velocity`` mirrors an unset ``min_velocity`` again;
    ``resolved`` holds the limits as applied. (No slots: ``resolved`` is cached on the
    instance, and as a field every dump would carry it.)"""

    min_velocity: float | None = None
    max_velocity: float | None = None
    max_acceleration: float | None = None
    max_deceleration: float | None = None
    max_acceleration_reverse: float | None = None
    max_deceleration_reverse: float | None = None
    min_jerk: float | None = None
    max_jerk: float | None = None
    min_acceleration: float | None = None

    def __post_init__(self) -> None:
        raw: dict[str, float | None] = {}
        for name in _NAMES:
            value = getattr(self, name)
            if value is None:
                raw[name] = None
                continue
            if isinstance(value, bool):
                raise ValueError(f"{name} must be a number or None, got {value!r}")
            try:
                f = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number or None, got {value!r}") from None
            if math.isfinite(f) and abs(f) > MAX_LIMIT:
                raise ValueError(f"{name} must be within +-{MAX_LIMIT:g}, got {value!r}")
            raw[name] = None if math.isnan(f) else f

        def sign_check(name: str, want_nonneg: bool) -> None:
            value = raw[name]
            if value is None:
                return
            if want_nonneg and value < 0.0:
                raise ValueError(f"{name} must be >= 0 (or unset for unlimited), got {value!r}")
            if not want_nonneg and value > 0.0:
                raise ValueError(f"{name} must be <= 0 (or unset for unlimited), got {value!r}")

        for name in ("max_velocity", "max_acceleration", "max_deceleration_reverse", "max_jerk"):
            sign_check(name, True)
        for name in (
            "min_velocity",
            "max_deceleration",
            "max_acceleration_reverse",
            "min_jerk",
            "min_acceleration",
        ):
            sign_check(name, False)
        for name in _NAMES:
            object.__setattr__(self, name, raw[name])
        self.resolved  # noqa: B018  (a min_acceleration clash is refused here, not at a tick)

    @cached_property
    def resolved(self) -> SpeedBounds:
        """The limits as applied: every unset one filled in as ROS does."""
        return _resolve({name: getattr(self, name) for name in _NAMES})

    @property
    def has_velocity_limits(self) -> bool:
        return self.max_velocity is not None

    @property
    def has_acceleration_limits(self) -> bool:
        return self.max_acceleration is not None

    @property
    def has_jerk_limits(self) -> bool:
        return self.max_jerk is not None

    def limit_velocity(self, v: float) -> float:
        v = require_finite("v", v)
        return _clamp(v, self.resolved.min_velocity, self.max_velocity)

    def limit_acceleration(self, v: float, v0: float, dt: float) -> float:
        v, v0, dt = _check(v, v0, 0.0, dt)
        return self._acceleration(v, v0, dt)

    def limit_jerk(self, v: float, v0: float, v1: float, dt: float) -> float:
        v, v0, v1, dt = _check4(v, v0, v1, dt)
        return self._jerk(v, v0, v1, dt)

    def limit(self, v: float, v0: float, v1: float, dt: float) -> float:
        """Limit v given the previous command v0 and the one before it, v1, over step dt."""
        v, v0, v1, dt = _check4(v, v0, v1, dt)
        v = self._jerk(v, v0, v1, dt)
        v = self._acceleration(v, v0, dt)
        return _clamp(v, self.resolved.min_velocity, self.max_velocity)

    def _acceleration(self, v: float, v0: float, dt: float) -> float:
        b = self.resolved
        if b.max_acceleration is None:
            return v
        if v0 > 0.0:
            low, high = b.max_deceleration, b.max_acceleration
        elif v0 < 0.0:
            low, high = b.max_acceleration_reverse, b.max_deceleration_reverse
        else:
            low, high = b.max_acceleration_reverse, b.max_acceleration
        assert low is not None and high is not None
        return v0 + _clamp(v - v0, low * dt, high * dt)

    def _jerk(self, v: float, v0: float, v1: float, dt: float) -> float:
        b = self.resolved
        if b.max_jerk is None or b.min_jerk is None:
            return v
        dv, dv0 = v - v0, v0 - v1
        if (dv - dv0) * dv <= 0.0:
            return v
        dt2 = dt * dt
        return v0 + dv0 + _clamp(dv - dv0, b.min_jerk * dt2, b.max_jerk * dt2)


def _resolve(given: dict[str, float | None]) -> SpeedBounds:
    """Every unset limit as ROS fills it in (the module's docstring), from the given ones."""
    raw = dict(given)
    if raw["min_acceleration"] is not None:
        # What it fills in; given as well, only a different value clashes: a log written
        # before 2026-12-24 holds the older API's keys beside the ones it filled in.
        filled = {"max_deceleration": raw["min_acceleration"],
                  "max_acceleration_reverse": raw["min_acceleration"],
                  "max_deceleration_reverse": raw["max_acceleration"]}
        clash = [n for n, v in filled.items() if raw[n] is not None and raw[n] != v]
        if clash:
            raise ValueError(
                f"min_acceleration (older API) cannot be combined with {', '.join(clash)}"
            )
        raw["max_deceleration"] = raw["max_acceleration_reverse"] = raw["min_acceleration"]
        # The older limiter's upper bound is max_acceleration whatever the sign of v0.
        raw["max_deceleration_reverse"] = raw["max_acceleration"]
    # A max_* unset disables the limit, whatever the min_*; an unset min_* mirrors the max_*.
    if raw["max_velocity"] is None:
        raw["min_velocity"] = None
    elif raw["min_velocity"] is None:
        raw["min_velocity"] = -raw["max_velocity"]
    if raw["max_jerk"] is None:
        raw["min_jerk"] = None
    elif raw["min_jerk"] is None:
        raw["min_jerk"] = -raw["max_jerk"]
    max_acc = raw["max_acceleration"]
    if max_acc is None:
        for n in ("max_deceleration", "max_acceleration_reverse", "max_deceleration_reverse"):
            raw[n] = None
    else:
        if raw["max_acceleration_reverse"] is None:
            raw["max_acceleration_reverse"] = -max_acc
        if raw["max_deceleration"] is None:
            raw["max_deceleration"] = raw["max_acceleration_reverse"]
        if raw["max_deceleration_reverse"] is None:
            dec = raw["max_deceleration"]
            assert dec is not None
            raw["max_deceleration_reverse"] = -dec
    del raw["min_acceleration"]
    return SpeedBounds(**raw)


def _check(v: float, v0: float, v1: float, dt: float) -> tuple[float, float, float]:
    out = _check4(v, v0, v1, dt)
    return out[0], out[1], out[3]


def _check4(v: float, v0: float, v1: float, dt: float) -> tuple[float, float, float, float]:
    v = require_finite("v", v)
    v0 = require_finite("v0", v0)
    v1 = require_finite("v1", v1)
    dt = require_finite("dt", dt)
    if dt <= 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    return v, v0, v1, dt


class BodyLimiterState(NamedTuple):
    """The two previous limited commands (v, w), most recent first, as ROS keeps them."""

    last: tuple[float, float] = (0.0, 0.0)
    second_to_last: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class BodyLimiter:
    """One ``SpeedLimiter`` for the linear velocity v and one for the angular velocity w."""

    linear: SpeedLimiter = field(default_factory=SpeedLimiter)
    angular: SpeedLimiter = field(default_factory=SpeedLimiter)

    def limit(
        self,
        v: float,
        w: float,
        last: tuple[float, float],
        second_to_last: tuple[float, float],
        dt: float,
    ) -> tuple[float, float]:
        """Limit the command (v, w) given the two previous commands."""
        return (
            self.linear.limit(v, last[0], second_to_last[0], dt),
            self.angular.limit(w, last[1], second_to_last[1], dt),
        )

    def step(
        self, state: BodyLimiterState, v: float, w: float, dt: float
    ) -> tuple[BodyLimiterState, tuple[float, float]]:
        """Pure step: limit (v, w) against ``state`` and return the shifted state with it."""
        out = self.limit(v, w, state.last, state.second_to_last, dt)
        return BodyLimiterState(out, state.last), out
