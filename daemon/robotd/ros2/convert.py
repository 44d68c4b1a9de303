"""robotd values <-> ROS 2 messages. Pure: no clock, no I/O.

Out: the tick's ``odom`` and ``wheels`` payloads (the bus shapes) become Odometry, TFMessage
and JointState; the status payload becomes a DiagnosticArray. In: Twist, TwistStamped and
PoseStamped become the (v, w) or (x, y, theta) robotd's command port takes, or a
:class:`CommandError` saying what is wrong with them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from robotd.ros2.types import T, header, stamp_ns


class CommandError(ValueError):
    """A ROS command robotd refuses (the text says why)."""


@dataclass(frozen=True, slots=True)
class Frames:
    """Frame and joint names, with the fleet prefix applied (``bot1/odom``...)."""

    odom: str
    base: str
    left_joint: str
    right_joint: str

    @classmethod
    def with_prefix(cls, prefix: str) -> Frames:
        return cls(
            f"{prefix}odom",
            f"{prefix}base_link",
            f"{prefix}left_wheel_joint",
            f"{prefix}right_wheel_joint",
        )


def _covariance(diagonal: Sequence[float]) -> Any:
    import numpy as np

    return np.diag(np.asarray(diagonal, dtype=np.float64)).reshape(36)


def _yaw_quaternion(theta: float) -> Any:
    return T["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0)
    )


def odometry(
    stamp: int,
    odom: Mapping[str, Any],
    frames: Frames,
    pose_covariance: Sequence[float],
    twist_covariance: Sequence[float],
) -> Any:
    """``odom`` payload -> nav_msgs/msg/Odometry (pose in odom, twist in base_link)."""
    point = T["geometry_msgs/msg/Point"](x=float(odom["x"]), y=float(odom["y"]), z=0.0)
    pose = T["geometry_msgs/msg/Pose"](position=point, orientation=_yaw_quaternion(odom["theta"]))
    vector = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](
        linear=vector(x=float(odom["v"]), y=0.0, z=0.0),
        angular=vector(x=0.0, y=0.0, z=float(odom["w"])),
    )
    return T["nav_msgs/msg/Odometry"](
        header=header(stamp, frames.odom),
        child_frame_id=frames.base,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=pose, covariance=_covariance(pose_covariance)
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=_covariance(twist_covariance)
        ),
    )


def transform(stamp: int, odom: Mapping[str, Any], frames: Frames) -> Any:
    """``odom`` payload -> tf2_msgs/msg/TFMessage with the one odom -> base_link transform."""
    vector = T["geometry_msgs/msg/Vector3"]
    stamped = T["geometry_msgs/msg/TransformStamped"](
        header=header(stamp, frames.odom),
        child_frame_id=frames.base,
        transform=T["geometry_msgs/msg/Transform"](
            translation=vector(x=float(odom["x"]), y=float(odom["y"]), z=0.0),
            rotation=_yaw_quaternion(odom["theta"]),
        ),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[stamped])


def joint_state(
    stamp: int, wheels: Mapping[str, Any], frames: Frames, counts_per_rev: tuple[float, float]
) -> Any:
    """``wheels`` payload -> sensor_msgs/msg/JointState: wheel angle (rad, from the encoder
    counts) and measured speed (rad/s); no effort."""
    import numpy as np

    left, right = wheels["left"], wheels["right"]
    position = [
        2.0 * math.pi * left["counts"] / counts_per_rev[0],
        2.0 * math.pi * right["counts"] / counts_per_rev[1],
    ]
    return T["sensor_msgs/msg/JointState"](
        header=header(stamp, ""),
        name=[frames.left_joint, frames.right_joint],
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray([left["measured"], right["measured"]], dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )


def _flatten(value: Any, prefix: str) -> list[tuple[str, str]]:
    if isinstance(value, Mapping):
        out: list[tuple[str, str]] = []
        for key, item in value.items():
            out += _flatten(item, f"{prefix}.{key}" if prefix else str(key))
        return out
    return [(prefix, "" if value is None else str(value))]


def diagnostics(stamp: int, status: Mapping[str, Any], hardware_id: str) -> Any:
    """Status payload -> diagnostic_msgs/msg/DiagnosticArray: one entry, ERROR while the
    link is not up, WARN while an e-stop is latched or inputs are being refused, else OK;
    every status field as a key/value pair."""
    status_cls = T["diagnostic_msgs/msg/DiagnosticStatus"]
    link = status.get("link") or {}
    estop = status.get("estop") or {}
    if link.get("state", "up") != "up":
        level, message = status_cls.ERROR, f"link {link.get('state')}: {link.get('reason') or ''}"
    elif estop.get("latched"):
        level, message = status_cls.WARN, f"e-stop latched: {estop.get('reason') or ''}".strip()
    else:
        level, message = status_cls.OK, f"mode {status.get('mode', '?')}"
    key_value = T["diagnostic_msgs/msg/KeyValue"]
    values = [key_value(key=k, value=v) for k, v in _flatten(status, "")]
    entry = status_cls(
        level=level,
        name=f"robotd: {hardware_id}",
        message=message,
        hardware_id=hardware_id,
        values=values,
    )
    return T["diagnostic_msgs/msg/DiagnosticArray"](header=header(stamp, ""), status=[entry])


def _finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise CommandError(f"{name} is {value}")


def twist_command(message: Any) -> tuple[float, float]:
    """geometry_msgs/msg/Twist -> (v, w): linear.x and angular.z; a differential drive has
    no other axes, so the other four fields are not used (but must be finite)."""
    linear, angular = message.linear, message.angular
    _finite(
        **{
            "linear.x": linear.x, "linear.y": linear.y, "linear.z": linear.z,
            "angular.x": angular.x, "angular.y": angular.y, "angular.z": angular.z,
        }
    )
    return float(linear.x), float(angular.z)


def twist_stamped_command(message: Any, now_ns: int, max_age: float) -> tuple[float, float]:
    """geometry_msgs/msg/TwistStamped -> (v, w), refused when its stamp is more than
    ``max_age`` seconds old (teleop queued behind a stalled link must not replay) or as far
    in the future (a clock that cannot be trusted)."""
    age = (now_ns - stamp_ns(message.header.stamp)) / 1e9
    if age > max_age:
        raise CommandError(f"stamp is {age:.3f} s old (max_command_age {max_age} s)")
    if age < -max_age:
        raise CommandError(f"stamp is {-age:.3f} s in the future: clocks not synchronised?")
    return twist_command(message.twist)


def goal_command(message: Any, odom_frame: str) -> tuple[float, float, float]:
    """geometry_msgs/msg/PoseStamped in the odom frame -> (x, y, theta); theta is the yaw of
    the (normalised) orientation."""
    frame = message.header.frame_id
    if frame != odom_frame:
        raise CommandError(f"frame {frame!r} is unknown: goals are taken in {odom_frame!r}")
    p, q = message.pose.position, message.pose.orientation
    _finite(x=p.x, y=p.y, z=p.z, **{"orientation.x": q.x, "orientation.y": q.y,
                                    "orientation.z": q.z, "orientation.w": q.w})
    # Scaled by the largest component first: squared, components near 1e200 overflowed (and
    # near 1.8e308 even math.hypot does), and the goal was taken with heading 0.
    largest = max(abs(q.x), abs(q.y), abs(q.z), abs(q.w))
    if largest == 0.0:
        raise CommandError("orientation is a zero quaternion")
    x, y, z, w = q.x / largest, q.y / largest, q.z / largest, q.w / largest
    scaled = math.hypot(x, y, z, w)  # in [1, 2]
    if largest * scaled < 1e-6:
        raise CommandError("orientation is a zero quaternion")
    x, y, z, w = x / scaled, y / scaled, z / scaled, w / scaled
    theta = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(p.x), float(p.y), theta
