"""The ROS 2 message types robotd speaks, through rosbags' type store (Jazzy definitions).

rosbags supplies the standard message definitions, the CDR (de)serialiser and the RIHS01
type hashes computed from the definitions; nothing here is typed in by hand but the type
names. Importing this module imports rosbags: only the bridge and the ros2 log profile do.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"

STORE = get_typestore(Stores.ROS2_JAZZY)
T: Any = STORE.types
"""Message classes by ROS name, e.g. ``T[ODOMETRY]``."""


class DecodeError(ValueError):
    """CDR bytes that do not decode as the expected type."""


@dataclass(frozen=True, slots=True)
class RosType:
    name: str
    """``pkg/msg/Name``."""
    dds: str
    """``pkg::msg::dds_::Name_``: the name rmw_zenoh puts in keys and tokens."""
    hash: str
    """``RIHS01_<sha256 hex>``."""


@cache
def ros_type(name: str) -> RosType:
    pkg, kind, short = name.split("/")
    return RosType(name, f"{pkg}::{kind}::dds_::{short}_", STORE.hash_rihs01(name))


def from_dds(dds: str) -> str | None:
    """``pkg::msg::dds_::Name_`` back to ``pkg/msg/Name`` (None if it is not that shape)."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@cache
def msgdef(name: str) -> str:
    """The ``ros2msg`` text of a type with its dependencies (MCAP schema data)."""
    text, _ = STORE.generate_msgdef(name, ros_version=2)
    return text


def encode(message: Any, name: str) -> bytes:
    """CDR little-endian with its 4-byte encapsulation header."""
    return bytes(STORE.serialize_cdr(message, name))


def decode(data: bytes, name: str) -> Any:
    try:
        return STORE.deserialize_cdr(data, name)
    except SerdeError as exc:  # rosbags wraps struct, index and UTF-8 errors in it
        raise DecodeError(f"not a valid CDR {name}: {exc}") from None


def stamp(stamp_ns: int) -> Any:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=stamp(stamp_ns), frame_id=frame_id)


def stamp_ns(time: Any) -> int:
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)
