"""The ros2 log profile: a real MCAP written by robotd's sink, read back by rosbags' rosbag2
reader (the one ROS tools' format is checked against) and by the mcap library."""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from robotd.config import Settings
from robotd.logs.salvage import salvage
from robotd.logs.sink import McapLogSink
from robotd.ros2 import types as rt
from robotd.ros2.log_profile import STRING, Ros2LogProfile
from robotd.sim import SimBase
from tests.daemon.harness import running_daemon
from tests.logs.synthetic import METADATA, run_messages, topic_schemas


def _write(directory: Path, ticks: int, pause: float = 0.0) -> tuple[Path, Counter[str]]:
    """``pause``: s between ticks' worth of records, so that the 10 ms flushes cut chunks."""
    sink = McapLogSink(directory, schemas=topic_schemas(), metadata=METADATA, fsync=False,
                       flush_seconds=0.01, profile=Ros2LogProfile(Settings()))
    sink.start()
    offered: Counter[str] = Counter()
    for n, (topic, payload, t) in enumerate(run_messages(ticks)):
        sink.log(topic, payload, t)
        offered[topic] += 1
        if pause and n % 10 == 0:
            time.sleep(pause)
    sink.close()
    (path,) = directory.glob("*.mcap")
    return path, offered


def test_rosbags_reads_types_qos_and_messages(tmp_path: Path) -> None:
    path, offered = _write(tmp_path, 50)
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/odom"] == rt.ODOMETRY
        assert types["/tf"] == rt.TF_MESSAGE
        assert {t for t, m in types.items() if m == STRING} == set(offered) - {"/odom", "/tf"}
        for connection in reader.connections:
            assert connection.ext.serialization_format == "cdr"
            (qos,) = connection.ext.offered_qos_profiles
            assert qos.reliability.name == "RELIABLE" and qos.durability.name == "VOLATILE"
            assert qos.depth == (100 if connection.topic == "/tf" else 10)
        counts: Counter[str] = Counter()
        last: dict[str, object] = {}
        for connection, _t, raw in reader.messages():
            last[connection.topic] = rt.STORE.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
    assert counts == offered
    odom = last["/odom"]
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"  # type: ignore[attr-defined]
    q = odom.pose.pose.orientation  # type: ignore[attr-defined]
    assert math.isclose(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w, 1.0)
    status = json.loads(last["/status"].data)  # type: ignore[attr-defined]
    assert isinstance(status, dict)


def test_channel_metadata_and_schemas(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, 5)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    odom = channels["/odom"]
    assert odom.message_encoding == "cdr"
    assert odom.metadata["topic_type_hash"] == rt.STORE.hash_rihs01(rt.ODOMETRY)
    assert "history: keep_last" in odom.metadata["offered_qos_profiles"]
    schema = summary.schemas[odom.schema_id]
    assert (schema.name, schema.encoding) == (rt.ODOMETRY, "ros2msg")
    assert b"MSG: geometry_msgs/PoseWithCovariance" in schema.data


def test_a_robotd_run_reads_back_with_rosbags(tmp_path: Path) -> None:
    """A real robotd on a simulated base, ``[log] profile = "ros2"``, stopped with SIGTERM."""
    config = tmp_path / "robotd.toml"
    config.write_text('[log]\nprofile = "ros2"\n')
    base = SimBase(link_path=tmp_path / "robot-base").start()
    try:
        with running_daemon(tmp_path, base.path, "--config", str(config), name="l1") as (
                daemon, client):
            client.drive(0.2, 0.3, 1.0)
            assert daemon.stop() == 0
    finally:
        base.close()
    (path,) = (tmp_path / "logs").glob("*.mcap")
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/odom"] == rt.ODOMETRY and types["/tf"] == rt.TF_MESSAGE
        odoms = [rt.STORE.deserialize_cdr(raw, c.msgtype)
                 for c, _t, raw in reader.messages() if c.topic == "/odom"]
    assert len(odoms) >= 10
    assert max(o.twist.twist.linear.x for o in odoms) > 0.1
    assert all(o.header.frame_id == "odom" for o in odoms)


def test_a_torn_ros2_log_is_salvaged_readable(tmp_path: Path) -> None:
    """A file cut short (no summary, torn last chunk) is rewritten with the ros2 profile."""
    path, _ = _write(tmp_path / "run", 100, pause=0.003)
    data = path.read_bytes()
    torn = tmp_path / "torn.mcap.active"
    torn.write_bytes(data[: len(data) * 2 // 3])
    report = salvage(torn)
    assert report.output is not None and report.messages > 0
    with Reader(Path(report.output)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections}["/odom"] == rt.ODOMETRY
        assert sum(1 for _ in reader.messages()) == report.messages


def test_the_profile_brings_its_own_schemas_so_no_json_schema_is_generated(
    tmp_path: Path,
) -> None:
    asked: list[int] = []

    def json_schemas() -> dict[str, tuple[str, dict[str, object]]]:
        asked.append(1)
        return topic_schemas()

    sink = McapLogSink(tmp_path, schemas=json_schemas, metadata=METADATA, fsync=False,
                       profile=Ros2LogProfile(Settings()))
    sink.start()
    logged = list(run_messages(5))
    for topic, payload, t in logged:
        sink.log(topic, payload, t)
    sink.log("/not/in/the/contract", {"x": 1}, 10**18)  # a String channel, not "unknown"
    sink.close()
    assert asked == []
    status = sink.status()
    assert status["written"] == len(logged) + 1 and status["invalid"] == 0
    assert status["unknown_topics"] == []
