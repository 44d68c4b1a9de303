"""Kinematics of the course: encoder pulses -> wheel travel, (v, w) <-> wheel speeds, planar arm.

Unit-agnostic: lengths in whatever unit ``radius``/``track`` use (the course's challenge uses cm;
the daemon uses m), angles in rad, time in s. Wheel angular speeds are in rad/s.

Notation (course): r wheel radius, b track (wheel-to-wheel distance), C pulses per revolution,
N pulses, D_L / D_R wheel displacements, v linear and w angular body velocity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from robotd.core.angles import require_finite, wrap_angle

__all__ = [
    "arm_fk",
    "arm_ik_one_link",
    "body_velocity",
    "body_velocity_from_pulses",
    "wheel_angular_speed",
    "wheel_speeds",
    "wheel_travel",
]

_TWO_PI = 2.0 * math.pi


def _positive(name: str, value: float) -> float:
    f = require_finite(name, value)
    if f <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return f


def wheel_travel(pulses: float, radius: float, counts_per_rev: float) -> float:
    """Linear wheel displacement for N pulses: D = 2*pi*r / C * N (course: D_L, D_R)."""
    n = require_finite("pulses", pulses)
    r = _positive("radius", radius)
    c = _positive("counts_per_rev", counts_per_rev)
    return _TWO_PI * r / c * n


def wheel_angular_speed(pulses: float, counts_per_rev: float, dt: float) -> float:
    """Wheel angular speed in rad/s from N pulses counted over dt: 2*pi*N / C / dt."""
    n = require_finite("pulses", pulses)
    c = _positive("counts_per_rev", counts_per_rev)
    t = _positive("dt", dt)
    return _TWO_PI * n / c / t


def wheel_speeds(v: float, w: float, radius: float, track: float) -> tuple[float, float]:
    """Inverse kinematics: body (v, w) -> wheel angular speeds (w_left, w_right) in rad/s.

    Course: w_left = (v - b/2 * w) / r, w_right = (v + b/2 * w) / r.
    """
    v = require_finite("v", v)
    w = require_finite("w", w)
    r = _positive("radius", radius)
    b = _positive("track", track)
    half = 0.5 * b * w
    return (v - half) / r, (v + half) / r


def body_velocity(
    w_left: float, w_right: float, radius: float, track: float
) -> tuple[float, float]:
    """Forward kinematics: wheel angular speeds (rad/s) -> body (v, w); inverse of wheel_speeds.

    v = r * (w_right + w_left) / 2, w = r * (w_right - w_left) / b.
    """
    wl = require_finite("w_left", w_left)
    wr = require_finite("w_right", w_right)
    r = _positive("radius", radius)
    b = _positive("track", track)
    return r * (wr + wl) / 2.0, r * (wr - wl) / b


def body_velocity_from_pulses(
    n_left: float,
    n_right: float,
    radius: float,
    track: float,
    counts_per_rev: float | tuple[float, float],
    dt: float,
) -> tuple[float, float]:
    """The course's "Calculate Pose 2", step 2: real (v, w) from pulses counted over dt.

    v = 2*pi*r/C * (N_R + N_L)/2 / dt,  w = 2*pi*r/C * (N_R - N_L)/b / dt.
    ``counts_per_rev`` is one C for both wheels, or ``(C_L, C_R)`` (course: D_L uses C_L).
    """
    if isinstance(counts_per_rev, tuple):
        if len(counts_per_rev) != 2:
            raise ValueError(
                f"counts_per_rev must be one number or (C_L, C_R), got {counts_per_rev!r}"
            )
        c_left, c_right = counts_per_rev
    else:
        c_left = c_right = counts_per_rev
    d_left = wheel_travel(n_left, radius, c_left)
    d_right = wheel_travel(n_right, radius, c_right)
    b = _positive("track", track)
    t = _positive("dt", dt)
    return (d_right + d_left) / 2.0 / t, (d_right - d_left) / b / t


def arm_fk(lengths: Sequence[float], joint_angles: Sequence[float]) -> tuple[float, float]:
    """Forward kinematics of a planar serial chain (the course's manipulator slides).

    Each joint angle is relative to the previous link: x = sum r_i cos(theta_1 + ... + theta_i),
    y = sum r_i sin(...). One link: x = r1 cos t1; two: x = r1 cos t1 + r2 cos(t1 + t2).
    Zero links is the origin.
    """
    if len(lengths) != len(joint_angles):
        raise ValueError(
            f"lengths and joint_angles must have the same length, got {len(lengths)} and "
            f"{len(joint_angles)}"
        )
    x = y = heading = 0.0
    for i, (length, angle) in enumerate(zip(lengths, joint_angles, strict=True)):
        r = require_finite(f"lengths[{i}]", length)
        heading += require_finite(f"joint_angles[{i}]", angle)
        x += r * math.cos(heading)
        y += r * math.sin(heading)
    return x, y


def arm_ik_one_link(x: float, y: float) -> tuple[float, float]:
    """Inverse kinematics of the one-link arm: theta1 = atan2(y, x), r = sqrt(x^2 + y^2).

    At the origin the angle is undefined; atan2(0, 0) = 0 is returned with r = 0. theta1 is in
    (-pi, pi] as every returned angle (atan2(-0.0, -1) is -pi: folded to pi).
    """
    x = require_finite("x", x)
    y = require_finite("y", y)
    return wrap_angle(math.atan2(y, x)), math.hypot(x, y)
