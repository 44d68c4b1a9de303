"""Angle helpers shared by the core: one wrap convention, (-pi, pi], everywhere."""

from __future__ import annotations

import math

__all__ = ["angle_diff", "require_finite", "wrap_angle"]

_TWO_PI = 2.0 * math.pi


def require_finite(name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``name`` if NaN, inf or not a number."""
    if type(value) is float and value - value == 0.0:  # a finite float, the usual case: fast
        return value
    if type(value) is int:  # encoder counts: float() is all the checking an int needs
        return float(value)
    if isinstance(value, str | bytes | bool):  # float("1") and float(True) would pass silently
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return f


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]: pi maps to pi, -pi maps to pi (REP-103 convention).

    ``math.remainder`` gives the exactly-rounded representative in [-pi, pi] (no drift from
    repeated subtraction, even for huge angles); only the lower end needs folding.
    """
    a = math.remainder(require_finite("angle", a), _TWO_PI)
    return math.pi if a <= -math.pi else a


def angle_diff(a: float, b: float) -> float:
    """Smallest signed rotation taking ``b`` to ``a``, in (-pi, pi]."""
    return wrap_angle(a - b)
