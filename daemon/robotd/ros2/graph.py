"""What robotd declares on the ROS graph: its node, publishers and subscriptions.

Pure: from the ``[ros2]`` settings and the session's Zenoh id to the list of endpoints, each
with its data key, liveliness token and GID. Topic names follow ROS conventions: ``/tf`` and
``/diagnostics`` are absolute (as tf2's broadcaster and diagnostic_updater publish them), the
others are relative to the node's namespace.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from robotd.ros2 import types as rt
from robotd.ros2.wire import Entity, Qos, Token, TopicInfo, data_key, gid, resolve


@dataclass(frozen=True, slots=True)
class Endpoint:
    role: str
    """Short name robotd uses: ``odom``, ``tf``, ``joint_states``, ``diagnostics``,
    ``cmd_vel``, ``goal_pose``."""
    ros_type: rt.RosType
    topic: str
    """Fully qualified topic name."""
    key: str
    """The Zenoh key of the data."""
    token: str
    """The liveliness key announcing this endpoint."""
    gid: bytes

    @property
    def topic_prefix(self) -> str:
        """The data key without type and hash: a subscriber listens to ``prefix/*/*`` so that
        samples of the wrong type reach robotd and can be refused with a reason."""
        return self.key.rsplit("/", 2)[0]


_PUBLISHED: tuple[tuple[str, str, str, int], ...] = (
    ("odom", "odom", rt.ODOMETRY, 10),
    ("tf", "/tf", rt.TF_MESSAGE, 100),
    ("joint_states", "joint_states", rt.JOINT_STATE, 10),
    ("diagnostics", "/diagnostics", rt.DIAGNOSTIC_ARRAY, 10),
)


@dataclass(frozen=True, slots=True)
class Graph:
    node_token: str
    publishers: dict[str, Endpoint]
    subscriptions: dict[str, Endpoint]

    def tokens(self) -> list[str]:
        return [
            self.node_token,
            *(e.token for e in self.publishers.values()),
            *(e.token for e in self.subscriptions.values()),
        ]


def build(
    zid: str,
    domain_id: int,
    namespace: str,
    node_name: str,
    cmd_vel_type: Literal["Twist", "TwistStamped"],
) -> Graph:
    def node_token(eid: int, entity: Entity, topic: TopicInfo | None) -> str:
        return Token(
            domain_id, zid, "0", str(eid), entity, "/", namespace, node_name, topic
        ).key()

    def endpoint(eid: int, entity: Entity, role: str, name: str, type_name: str,
                 depth: int) -> Endpoint:
        ros_type = rt.ros_type(type_name)
        topic = resolve(namespace, name)
        token = node_token(eid, entity, TopicInfo(topic, ros_type.dds, ros_type.hash,
                                                  Qos(depth=depth)))
        key = data_key(domain_id, topic, ros_type.dds, ros_type.hash)
        return Endpoint(role, ros_type, topic, key, token, gid(token))

    publishers = {
        role: endpoint(eid, Entity.PUBLISHER, role, name, type_name, depth)
        for eid, (role, name, type_name, depth) in enumerate(_PUBLISHED, start=1)
    }
    cmd_type = rt.TWIST if cmd_vel_type == "Twist" else rt.TWIST_STAMPED
    first = len(_PUBLISHED) + 1
    subscriptions = {
        "cmd_vel": endpoint(first, Entity.SUBSCRIPTION, "cmd_vel", "cmd_vel", cmd_type, 10),
        "goal_pose": endpoint(
            first + 1, Entity.SUBSCRIPTION, "goal_pose", "goal_pose", rt.POSE_STAMPED, 10
        ),
    }
    return Graph(node_token(0, Entity.NODE, None), publishers, subscriptions)
