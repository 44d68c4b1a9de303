"""rmw_zenoh's wire conventions (pure functions) and the message conversions."""

from __future__ import annotations

import math
import struct

import pytest
import xxhash
from hypothesis import given
from hypothesis import strategies as st

from robotd.ros2 import convert, graph
from robotd.ros2 import types as rt
from robotd.ros2.wire import (
    ATTACHMENT_SIZE,
    BEST_EFFORT,
    TRANSIENT_LOCAL,
    Entity,
    Qos,
    Token,
    TopicInfo,
    WireError,
    data_key,
    decode_attachment,
    encode_attachment,
    gid,
    parse_qos,
    parse_token,
    qos_string,
    resolve,
)

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
TALKER = (
    "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/11/MP/%/%/talker/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
)
"""The publisher token of ROS 2's demo talker (depth 7) as rmw_zenoh declares it."""


def test_talker_token_as_rmw_zenoh_writes_it() -> None:
    token = Token(0, "aac3178e146ba6f1fc6e6a4085e77f21", "0", "11", Entity.PUBLISHER, "/", "",
                  "talker", TopicInfo("/chatter", "std_msgs::msg::dds_::String_",
                                      rt.ros_type("std_msgs/msg/String").hash, Qos(depth=7)))
    assert token.key() == TALKER
    assert parse_token(TALKER) == token


def test_token_with_fields_of_a_newer_release_still_parses() -> None:
    assert parse_token(TALKER + "/extra/fields").topic.name == "/chatter"  # type: ignore[union-attr]


@pytest.mark.parametrize("bad", [
    "@ros2_lv/0/zid/0/0/NN/%/%",  # too short
    "@other/0/zid/0/0/NN/%/%/n",
    "@ros2_lv/x/zid/0/0/NN/%/%/n",
    "@ros2_lv/0/zid/0/0/XX/%/%/n",
    "@ros2_lv/0/zid/0/1/MP/%/%/n/%t/T/H",  # no QoS
    "@ros2_lv/0/zid/0/1/MP/%/%/n/%t/T/H/bad",
])
def test_bad_tokens(bad: str) -> None:
    with pytest.raises(WireError):
        parse_token(bad)


def test_qos_strings() -> None:
    assert qos_string(Qos()) == "::,10:,:,:,,"
    assert qos_string(Qos(depth=42)) == "::,:,:,:,,"
    qos = Qos(reliability=BEST_EFFORT, durability=TRANSIENT_LOCAL, depth=5)
    assert qos_string(qos) == "2:1:,5:,:,:,,"
    assert parse_qos("2:1:,5:,:,:,,") == qos
    assert parse_qos("::,:,:,:,,") == Qos(depth=42)
    for bad in ("::", "a:::,:,:,,", "::1:,:,:,,"):
        with pytest.raises(WireError):
            parse_qos(bad)


names = st.from_regex(r"[a-z_][a-z0-9_]{0,8}", fullmatch=True)


@given(ns=st.lists(names, max_size=3), node=names, topic=st.lists(names, min_size=1, max_size=3),
       depth=st.integers(1, 1000), domain=st.integers(0, 232))
def test_tokens_round_trip(ns: list[str], node: str, topic: list[str], depth: int,
                           domain: int) -> None:
    namespace = "".join(f"/{n}" for n in ns)
    info = TopicInfo("/" + "/".join(topic), "a::msg::dds_::B_", "RIHS01_" + "ab" * 32,
                     Qos(depth=depth))
    token = Token(domain, "0123abcd", "3", "7", Entity.SUBSCRIPTION, "/", namespace, node, info)
    assert parse_token(token.key()) == token


def test_gid_is_xxh3_128_low_then_high_little_endian() -> None:
    value = xxhash.xxh3_128_intdigest(TALKER.encode())
    assert gid(TALKER) == struct.pack("<QQ", value & (2**64 - 1), value >> 64)
    assert len(gid(TALKER)) == 16


def test_attachment_round_trip_and_layout() -> None:
    g = bytes(range(16))
    raw = encode_attachment(5, 1_700_000_000_000_000_001, g)
    assert len(raw) == ATTACHMENT_SIZE == 33
    assert raw[:8] == (5).to_bytes(8, "little") and raw[16] == 16 and raw[17:] == g
    got = decode_attachment(raw)
    assert (got.sequence, got.source_time_ns, got.gid) == (5, 1_700_000_000_000_000_001, g)
    for bad in (None, b"", raw[:-1], raw + b"\0", raw[:16] + b"\x0f" + raw[17:]):
        with pytest.raises(WireError):
            decode_attachment(bad)


def test_keys_and_names() -> None:
    odom = rt.ros_type(rt.ODOMETRY)
    assert odom.dds == "nav_msgs::msg::dds_::Odometry_"
    assert odom.hash == rt.STORE.hash_rihs01(rt.ODOMETRY)
    assert data_key(3, "/bot1/odom/", odom.dds, odom.hash) == f"3/bot1/odom/{odom.dds}/{odom.hash}"
    assert resolve("", "odom") == "/odom" and resolve("/bot1", "odom") == "/bot1/odom"
    assert resolve("/bot1", "/tf") == "/tf"
    assert rt.from_dds(odom.dds) == rt.ODOMETRY and rt.from_dds("nonsense") is None


def test_graph_of_a_namespaced_node() -> None:
    g = graph.build("abcd", 7, "/bot1", "robotd", "TwistStamped")
    assert g.node_token == "@ros2_lv/7/abcd/0/0/NN/%/%bot1/robotd"
    assert g.publishers["odom"].topic == "/bot1/odom"
    assert g.publishers["tf"].topic == "/tf"
    cmd = g.subscriptions["cmd_vel"]
    assert cmd.ros_type.name == rt.TWIST_STAMPED and cmd.topic_prefix == "7/bot1/cmd_vel"
    assert parse_token(cmd.token).entity is Entity.SUBSCRIPTION
    assert len({e.gid for e in [*g.publishers.values(), *g.subscriptions.values()]}) == 6


def _pose(frame: str, yaw: float, q: tuple[float, float, float, float] | None = None) -> object:
    T = rt.T
    qx, qy, qz, qw = q if q is not None else (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return T[rt.POSE_STAMPED](
        header=rt.header(0, frame),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))


def test_goal_conversion() -> None:
    x, y, theta = convert.goal_command(_pose("odom", 2.5), "odom")
    assert (x, y) == (1.0, 2.0) and theta == pytest.approx(2.5)
    # An unnormalised quaternion gives the same yaw.
    assert convert.goal_command(_pose("odom", 0, (0, 0, 2.0, 2.0)), "odom")[2] == pytest.approx(
        math.pi / 2)
    # ... however large or small its components (squared, 1e200 overflowed: the yaw came out 0)
    for scale in (1e308, 1e200, 1e-3):
        assert convert.goal_command(_pose("odom", 0, (0, 0, scale, scale)), "odom")[2] == \
            pytest.approx(math.pi / 2)
        # (s, s, s, s) normalises to (1/2, 1/2, 1/2, 1/2): a yaw of pi/2 too (its norm, 2e308,
        # is beyond a float even for math.hypot)
        assert convert.goal_command(_pose("odom", 0, (scale,) * 4), "odom")[2] == \
            pytest.approx(math.pi / 2)
    with pytest.raises(convert.CommandError, match="unknown"):
        convert.goal_command(_pose("map", 0.0), "odom")
    with pytest.raises(convert.CommandError, match="zero quaternion"):
        convert.goal_command(_pose("odom", 0.0, (0, 0, 0, 0)), "odom")
    with pytest.raises(convert.CommandError, match="nan"):
        convert.goal_command(_pose("odom", 0.0, (0, 0, math.nan, 1)), "odom")


def _stamped(stamp_ns: int, vx: float) -> object:
    T = rt.T
    v = T["geometry_msgs/msg/Vector3"]
    return T[rt.TWIST_STAMPED](header=rt.header(stamp_ns, "base_link"), twist=T[rt.TWIST](
        linear=v(x=vx, y=0.0, z=0.0), angular=v(x=0.0, y=0.0, z=0.5)))


def test_twist_stamped_age() -> None:
    now = 1_700_000_000_000_000_000
    assert convert.twist_stamped_command(_stamped(now - 100_000_000, 0.2), now, 0.5) == (0.2, 0.5)
    with pytest.raises(convert.CommandError, match="old"):
        convert.twist_stamped_command(_stamped(now - 600_000_000, 0.2), now, 0.5)
    with pytest.raises(convert.CommandError, match="future"):
        convert.twist_stamped_command(_stamped(now + 600_000_000, 0.2), now, 0.5)
    with pytest.raises(convert.CommandError, match="old"):
        convert.twist_stamped_command(_stamped(0, 0.2), now, 0.5)


def test_odometry_round_trips_through_cdr() -> None:
    frames = convert.Frames.with_prefix("bot1/")
    odom = {"x": 1.5, "y": -2.0, "theta": -3.0, "v": 0.3, "w": -0.4}
    msg = convert.odometry(1_700_000_000_123_456_789, odom, frames, [1.0] * 6, [2.0] * 6)
    back = rt.decode(rt.encode(msg, rt.ODOMETRY), rt.ODOMETRY)
    assert back.header.frame_id == "bot1/odom" and back.child_frame_id == "bot1/base_link"
    assert rt.stamp_ns(back.header.stamp) == 1_700_000_000_123_456_789
    q = back.pose.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(-3.0)
    assert back.twist.twist.angular.z == -0.4 and back.pose.covariance[7] == 1.0


def test_diagnostics_levels() -> None:
    ok = convert.diagnostics(0, {"mode": "idle", "link": {"state": "up"}}, "bot")
    assert ok.status[0].level == 0
    down = convert.diagnostics(0, {"link": {"state": "down", "reason": "unplugged"}}, "bot")
    assert down.status[0].level == 2 and "unplugged" in down.status[0].message
    latched = convert.diagnostics(0, {"link": {"state": "up"},
                                      "estop": {"latched": True, "reason": "bump"}}, "bot")
    assert latched.status[0].level == 1
    keys = {kv.key for kv in ok.status[0].values}
    assert {"mode", "link.state"} <= keys


def test_garbage_cdr_is_a_decode_error() -> None:
    for data in (b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 60, b"\x07" * 64,
                 b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 2, 3) + b"\xff\xfe\x00" + b"\0" * 60):
        with pytest.raises(rt.DecodeError):
            rt.decode(data, rt.POSE_STAMPED)
