"""UMBmark (Borenstein & Feng, 1996): systematic odometry errors from two squares, corrected.

Pure. The robot drives a square of side ``L`` by its own odometry, clockwise and counter-
clockwise (straight legs, turns on the spot), from a start pose it should return to. Two
systematic errors make it miss:

- Type A, the track ``b``: every on-the-spot turn the odometry calls 90 deg is really
  ``90 deg + alpha`` (same sense in both directions, proportional to the turn);
- Type B, unequal wheel diameters: every leg the odometry calls straight really curves by
  ``beta`` (same sense in both directions: left when the right wheel is the larger).

In the start frame (x forward, y left) the return error ``e`` = where the robot really is minus
where its odometry believes it is (both relative to the start; the odometry's own belief, within
its goal tolerance of the start, is subtracted so that stopping short is no error). To first
order in alpha and beta (summing the four rotated legs; derived here, the paper uses another
frame and sign convention):

    e_ccw = 2 L (alpha + beta) * (1, -1)        e_cw = -2 L (beta - alpha) * (1, 1)

so, using all four numbers (least squares of the two estimates each):

    alpha = ((x_cw + x_ccw) + (y_cw - y_ccw)) / (8 L)
    beta  = ((x_ccw - x_cw) - (y_cw + y_ccw)) / (8 L)

and, as in the paper: the radius of the leg's arc ``R = (L / 2) / sin(beta / 2)``, the diameter
ratio ``E_d = D_R / D_L = (R + b/2) / (R - b/2)``, the per-wheel factors
``c_L = 2 / (E_d + 1)``, ``c_R = 2 / (1 / E_d + 1)`` (their mean stays 1), and the track factor
``E_b = (pi/2) / (pi/2 + alpha)``. A straight run of ``D`` that really covered ``D_true`` gives
the scale ``s = D_true / D`` of the mean radius; a turn on the spot scales with it too, so the
corrected track is ``E_b * s * b``. It is a first-order correction: a second pass takes what
is left.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

HALF_PI = math.pi / 2.0
PLAUSIBLE_RATIO = (0.9, 1.1)
"""A wheel diameter ratio (and a scale) outside this is a measuring mistake, not a robot."""
PLAUSIBLE_TRACK = (0.8, 1.25)


class ImplausibleError(ValueError):
    """Measurements that no real robot of this kind gives; the text says which and why."""


@dataclass(frozen=True, slots=True)
class ReturnErrors:
    """Centroids of the return errors, m, in the start frame (x forward, y left)."""

    x_cw: float
    y_cw: float
    x_ccw: float
    y_ccw: float

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ImplausibleError(f"{name} must be a finite number of m, got {value!r}")

    @property
    def e_max(self) -> float:
        """UMBmark's measure of systematic error: the larger centroid distance, m."""
        return max(math.hypot(self.x_cw, self.y_cw), math.hypot(self.x_ccw, self.y_ccw))


@dataclass(frozen=True, slots=True)
class Correction:
    alpha: float  # rad, extra turn per 90 deg turn
    beta: float  # rad, curvature per straight leg
    diameter_ratio: float  # E_d = D_R / D_L (true, relative to the configured)
    factor_left: float  # c_L: multiply the left wheel's radius
    factor_right: float  # c_R
    track_factor: float  # E_b
    scale: float  # s: multiply the mean radius

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _within(name: str, value: float, bounds: tuple[float, float], why: str) -> None:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise ImplausibleError(
            f"{name} {value:.4f} is outside the plausible {lo}..{hi} ({why}): measure again"
        )


def check_scale(scale: float) -> None:
    """ImplausibleError unless the straight run's true over believed distance is near 1: a
    wheel 21 % larger than configured went 1.21x, and its UMBmark squares 1.21 m a side with
    109 degree turns. That is no measuring mistake: the radius or counts_per_rev is wrong."""
    lo, hi = PLAUSIBLE_RATIO
    if not lo <= scale <= hi:
        raise ImplausibleError(
            f"the robot went {scale:.4f}x the distance its odometry counted, outside "
            f"{lo}..{hi}: controller.geometry.radius or counts_per_rev is wrong (C = 2 x "
            "channel-A pulses per motor revolution x gear ratio, firmware/README.md); fix it "
            "and calibrate again")


def correction(
    errors: ReturnErrors, side: float, track: float, scale: float = 1.0
) -> Correction:
    """The first-order UMBmark correction; ImplausibleError if the errors cannot be real."""
    for name, value in (("side", side), ("track", track), ("scale", scale)):
        if not math.isfinite(value) or value <= 0:
            raise ImplausibleError(f"{name} must be a positive number, got {value!r}")
    limit = side  # a return error as large as the square's side is no systematic error
    for name, value in asdict(errors).items():
        if abs(value) > limit:
            raise ImplausibleError(
                f"{name} = {value!r} m is larger than the square's side {side!r} m: measure again"
            )
    check_scale(scale)
    e = errors
    alpha = ((e.x_cw + e.x_ccw) + (e.y_cw - e.y_ccw)) / (8.0 * side)
    beta = ((e.x_ccw - e.x_cw) - (e.y_cw + e.y_ccw)) / (8.0 * side)
    if beta == 0.0:
        ratio = 1.0
    else:
        radius = (side / 2.0) / math.sin(beta / 2.0)
        ratio = (radius + track / 2.0) / (radius - track / 2.0)
    _within("wheel diameter ratio", ratio, PLAUSIBLE_RATIO, "right over left")
    track_factor = HALF_PI / (HALF_PI + alpha)
    _within("track factor", track_factor, PLAUSIBLE_TRACK, "true over configured track")
    return Correction(
        alpha=alpha,
        beta=beta,
        diameter_ratio=ratio,
        factor_left=2.0 / (ratio + 1.0),
        factor_right=2.0 / (1.0 / ratio + 1.0),
        track_factor=track_factor,
        scale=scale,
    )


def corrected_geometry(
    c: Correction, radius: float, track: float, factor_left: float, factor_right: float
) -> dict[str, float]:
    """The geometry keys after the correction, from their live values."""
    return {
        "radius": radius * c.scale,
        "track": track * c.track_factor * c.scale,
        "radius_factor_left": factor_left * c.factor_left,
        "radius_factor_right": factor_right * c.factor_right,
    }


def square(side: float, clockwise: bool) -> list[tuple[float, float, float]]:
    """The UMBmark square in the start frame: per corner (x, y, heading after its turn)."""
    sign = -1.0 if clockwise else 1.0
    corners = [(side, 0.0), (side, sign * side), (0.0, sign * side), (0.0, 0.0)]
    return [(x, y, sign * HALF_PI * (k + 1)) for k, (x, y) in enumerate(corners)]


def in_frame(
    origin: tuple[float, float, float], point: tuple[float, float, float]
) -> tuple[float, float]:
    """``point``'s position in the frame of ``origin`` (x forward, y left)."""
    x0, y0, th = origin
    dx, dy = point[0] - x0, point[1] - y0
    return dx * math.cos(th) + dy * math.sin(th), -dx * math.sin(th) + dy * math.cos(th)


def to_world(
    origin: tuple[float, float, float], x: float, y: float
) -> tuple[float, float]:
    """The inverse of ``in_frame``: a start-frame position in the world (odom) frame."""
    x0, y0, th = origin
    return x0 + x * math.cos(th) - y * math.sin(th), y0 + x * math.sin(th) + y * math.cos(th)
