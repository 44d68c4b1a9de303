"""A real ``robotd --sim --foxglove 127.0.0.1:PORT`` driven by a protocol-level client.

The client (``wsclient``) is written from the Foxglove WebSocket protocol's spec with plain
``websockets``; /tf and /scene are decoded with Foxglove's own protobuf definitions. One
daemon serves the whole module (each test its own connection); the e-stop test runs last.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.records import Channel
from mcap.stream_reader import StreamReader

from robotd.foxglove import inputs
from robotd.foxglove.server import LIVE_ONLY
from tests.conftest import pick_free_port
from tests.daemon.harness import Client, running_daemon
from tests.daemon_harness import Robotd, wait_for

from .wsclient import FoxgloveClient

NAME = "fox"
STILL = ("idle", "stop")


class Live:
    def __init__(self, daemon: Robotd, bus: Client, port: int) -> None:
        self.daemon, self.bus, self.port = daemon, bus, port

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def run(self, body: Callable[[FoxgloveClient], Awaitable[Any]]) -> Any:
        async def main() -> Any:
            client = await connect(self.url)
            try:
                return await body(client)
            finally:
                await client.close()

        return asyncio.run(main())

    def odom(self) -> dict[str, Any]:
        return self.bus.rec["odom"].latest()

    def wait_still(self) -> None:
        """Soft-stop and wait until the daemon took it (mode ``stop``: a fresh robot is
        ``idle``, so a test first on its daemon would not wait for a stop still on its way, and
        that stop would then cancel the test's goal) and the robot stands still."""
        self.bus.put("stop", b"{}")
        wait_for(lambda: self.odom()["mode"] == "stop" and abs(self.odom()["v"]) < 1e-3, 5)


async def connect(url: str, timeout: float = 20.0) -> FoxgloveClient:
    """The server starts with the daemon's other front-ends: retry until it listens."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client = await FoxgloveClient.connect(url)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    await client.wait_for(lambda: "/tf" in client.channels and client.services,
                          what="channels and services advertised")
    return client


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("foxglove")
    port = pick_free_port()
    config = tmp / "robotd.toml"
    config.write_text("[foxglove]\nallow_control = true\n")  # off unless asked, loopback too
    with running_daemon(tmp, "/nonexistent", "--sim", "--foxglove", f"127.0.0.1:{port}",
                        "--config", str(config), name=NAME) as (daemon, bus):
        yield Live(daemon, bus, port)


def twist(linear: float, angular: float) -> bytes:
    return json.dumps({"linear": {"x": linear, "y": 0.0, "z": 0.0},
                       "angular": {"x": 0.0, "y": 0.0, "z": angular}}).encode()


def pose_stamped(x: float, y: float, theta: float, frame: str = "odom") -> bytes:
    return json.dumps({
        "header": {"frame_id": frame, "stamp": {"sec": 0, "nsec": 0}},
        "pose": {"position": {"x": x, "y": y, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2),
                                 "w": math.cos(theta / 2)}},
    }).encode()


def wheel_pitch(tf: Any) -> float:
    return 2.0 * math.atan2(tf.rotation.y, tf.rotation.w)


# ---------------------------------------------------------------------- watching


def test_channels_are_advertised_with_their_schemas(live: Live) -> None:
    async def body(c: FoxgloveClient) -> None:
        got = {t: (ch["schemaName"], ch["encoding"]) for t, ch in c.channels.items()}
        assert got == {
            "/tf": ("foxglove.FrameTransforms", "protobuf"),
            "/pose": ("foxglove.PoseInFrame", "protobuf"),
            "/scene": ("foxglove.SceneUpdate", "protobuf"),
            "/log": ("foxglove.Log", "protobuf"),
            "/odom": ("robotd.Odom", "json"),
            "/wheels": ("robotd.Wheels", "json"),
            "/status": ("robotd.Status", "json"),
            "/events": ("robotd.Event", "json"),
        }
        odom_schema = json.loads(c.channels["/odom"]["schema"])
        assert {"x", "y", "theta", "mode"} <= set(odom_schema["properties"])
        assert c.channels["/tf"]["schemaEncoding"] == "protobuf"
        assert {"clientPublish", "parameters", "services"} <= set(
            c.server_info["capabilities"])
        assert c.server_info["supportedEncodings"] == ["json"]
        assert set(c.services) == {"stop", "estop", "release"}

    live.run(body)


def test_teleop_twist_drives_the_robot_and_tf_turns_the_wheels(live: Live) -> None:
    live.wait_still()

    async def body(c: FoxgloveClient) -> None:
        await c.subscribe("/tf", "/odom", "/scene")
        first = await c.wait_for(lambda: c.received("/tf"), what="/tf")
        tf0 = {t.child_frame_id: t for t in FrameTransforms.FromString(first[-1].payload)
               .transforms}
        assert tf0["base_link"].parent_frame_id == "odom"
        assert tf0["left_wheel"].parent_frame_id == "base_link"
        x0 = json.loads(c.received("/odom")[-1].payload)["x"] if c.received("/odom") else \
            live.odom()["x"]
        cid = await c.advertise("/cmd_vel", schema_name="geometry_msgs/Twist")
        for _ in range(15):  # 1.5 s at the Teleop panel's 10 Hz
            await c.publish(cid, twist(0.2, 0.0))
            await asyncio.sleep(0.1)
        odom = json.loads(c.received("/odom")[-1].payload)
        assert odom["x"] - x0 > 0.1, odom
        last = {t.child_frame_id: t for t in FrameTransforms.FromString(
            c.received("/tf")[-1].payload).transforms}
        assert last["base_link"].translation.x == pytest.approx(odom["x"], abs=0.05)
        # 0.1 m at r = 33 mm is about half a turn: the wheel frames turned.
        turned = wheel_pitch(last["left_wheel"]) - wheel_pitch(tf0["left_wheel"])
        assert abs(math.remainder(turned, 2 * math.pi)) > 0.3
        entities = [e for m in c.received("/scene")
                    for e in SceneUpdate.FromString(m.payload).entities]
        assert {"robot", "left_wheel", "right_wheel", "trail"} <= {e.id for e in entities}
        trail = [e for e in entities if e.id == "trail"][-1].lines[0].points
        assert len(trail) >= 5 and trail[-1].x > trail[0].x

    live.run(body)
    events = live.bus.rec["events"].snapshot()
    assert not any(e["kind"] == "rejected" and (e.get("data") or {}).get("source") == "foxglove"
                   for _t, e in events)


def test_goal_pose_is_reached(live: Live) -> None:
    live.wait_still()
    start = live.odom()
    t0 = time.monotonic()

    async def body(c: FoxgloveClient) -> None:
        await c.subscribe("/events", "/scene")
        gid = await c.advertise("/goal_pose", schema_name="geometry_msgs/msg/PoseStamped")
        await c.publish(gid, pose_stamped(start["x"] + 0.25, start["y"] + 0.1, 0.5))

        def reached() -> bool:
            return any(json.loads(m.payload)["kind"] == "goal_reached"
                       for m in c.received("/events"))

        await c.wait_for(reached, timeout=30, what="goal_reached on /events")
        arrows = [e for m in c.received("/scene")
                  for e in SceneUpdate.FromString(m.payload).entities if e.id == "goal"]
        assert arrows and arrows[0].arrows[0].pose.position.x == pytest.approx(
            start["x"] + 0.25)

    live.run(body)
    live.bus.wait_event("goal_reached", t0)
    end = live.odom()
    assert end["x"] == pytest.approx(start["x"] + 0.25, abs=0.03)
    assert end["y"] == pytest.approx(start["y"] + 0.1, abs=0.03)


def test_point_goal_in_base_link_is_moved_to_odom(live: Live) -> None:
    live.wait_still()
    start = live.odom()
    t0 = time.monotonic()

    async def body(c: FoxgloveClient) -> None:
        await c.subscribe("/events")
        pid = await c.advertise("/goal_point", schema_name="geometry_msgs/PointStamped")
        await c.publish(pid, json.dumps({"header": {"frame_id": "base_link"},
                                         "point": {"x": 0.2, "y": 0.0, "z": 0.0}}).encode())
        # connected until it is reached: a client that leaves stops its goal (below)
        await c.wait_for(lambda: any(json.loads(m.payload)["kind"] == "goal_reached"
                                     for m in c.received("/events")),
                         timeout=30, what="goal_reached on /events")

    live.run(body)
    accepted = live.bus.wait_event("goal_accepted", t0)
    assert accepted is not None
    live.bus.wait_event("goal_reached", t0, timeout=30)
    end = live.odom()
    ahead = (end["x"] - start["x"]) * math.cos(start["theta"]) + \
        (end["y"] - start["y"]) * math.sin(start["theta"])
    assert ahead == pytest.approx(0.2, abs=0.03)


def test_a_client_that_leaves_with_its_goal_running_stops_the_robot(live: Live) -> None:
    """Goals have no deadman: a Foxglove client that sent one and vanished (the SDK
    unadvertises its channels then) had left the robot driving with nobody watching."""
    live.wait_still()
    start = live.odom()
    t0 = time.monotonic()

    async def body(c: FoxgloveClient) -> None:
        gid = await c.advertise("/goal_pose", schema_name="geometry_msgs/msg/PoseStamped")
        await c.publish(gid, pose_stamped(start["x"] + 2.0, start["y"], 0.0))
        await asyncio.to_thread(live.bus.wait_event, "goal_accepted", t0)

    live.run(body)  # closes the client, the goal still far away
    live.bus.wait_event("stop", t0, timeout=10)
    wait_for(lambda: live.odom()["mode"] == "stop", 5)
    assert not list(live.bus.events_since(t0, "goal_reached"))


def test_a_client_that_leaves_after_another_took_over_stops_nothing(live: Live) -> None:
    """A client's goal, then robotctl's (the bus): the robot is robotctl's now. The client's
    leaving had sent a stop, which ended robotctl's goal."""
    live.wait_still()
    start = live.odom()
    t0 = time.monotonic()

    async def body(c: FoxgloveClient) -> None:
        gid = await c.advertise("/goal_pose", schema_name="geometry_msgs/msg/PoseStamped")
        await c.publish(gid, pose_stamped(start["x"] - 2.0, start["y"], 0.0))
        await asyncio.to_thread(live.bus.wait_event, "goal_accepted", t0)
        t1 = time.monotonic()
        live.bus.put("goal", {"x": start["x"] + 0.15, "y": start["y"]})
        await asyncio.to_thread(live.bus.wait_event, "goal_accepted", t1)

    live.run(body)  # the client leaves while the bus's goal runs
    live.bus.wait_event("goal_reached", t0, timeout=30)
    assert not list(live.bus.events_since(t0, "stop"))


def test_parameters_read_and_set_through_config_validation(live: Live) -> None:
    async def body(c: FoxgloveClient) -> None:
        got = await c.get_parameters(["controller.pid_left.kp", "controller.geometry.radius"])
        values = {p["name"]: p["value"] for p in got}
        assert values == {"controller.pid_left.kp": 6.0, "controller.geometry.radius": 0.033}
        everything = await c.get_parameters([])
        assert len(everything) > 30
        assert all(p["name"].startswith("controller.") for p in everything)
        new = await c.set_parameters([{"name": "controller.pid_left.kp", "value": 7.5,
                                       "type": "float64"}])
        assert new == [{"name": "controller.pid_left.kp", "type": "float64", "value": 7.5}]
        # A restart-only field, a string for a number, an unknown name: refused, unchanged.
        for bad, text in (
            ({"name": "controller.period", "value": 0.05}, "cannot change at run time"),
            ({"name": "controller.pid_left.ki", "value": "40"}, "expected a number"),
            ({"name": "controller.nope", "value": 1}, "no such parameter"),
            ({"name": "controller.pid_left.kd", "value": -3.0}, "controller.pid_left.kd"),
        ):
            back = await c.set_parameters([bad])
            assert all(p["value"] != bad["value"] for p in back), back
            await c.wait_for(lambda t=text: any(t in s for s in c.status_texts()),
                             what=f"status {text!r}")
        assert all(s.startswith("client ") for s in c.status_texts())

    live.run(body)
    ok, reply = live.bus.config()
    assert ok and reply["config"]["controller"]["pid_left"]["kp"] == 7.5
    assert reply["config"]["controller"]["geometry"]["radius"] == 0.033


# ---------------------------------------------------------------------- refusing


def test_bad_client_input_is_refused_and_motors_stay_still(live: Live) -> None:
    live.wait_still()
    t0 = time.monotonic()

    async def body(c: FoxgloveClient) -> None:
        await c.subscribe("/log", "/status")
        cid = await c.advertise("/cmd_vel")
        await c.publish(cid, b'{"linear": {"x": NaN}, "angular": {"z": 0}}')
        await c.publish(cid, b'{"linear": {"x": "0.3"}}')
        await c.publish(cid, b'{"linear": {"y": 0.3}}')
        await c.publish(cid, b"\x00\x01 not json")
        await c.publish(cid, b'{"linear": {"x": 0.3}}' + b" " * 70_000)
        cdr = await c.advertise("/cmd_vel", encoding="cdr")
        await c.publish(cdr, b"\x00\x01\x00\x00" + b"\x00" * 48)
        other = await c.advertise("/motors", schema_name="std_msgs/Int16")
        await c.publish(other, b'{"data": 255}')
        gid = await c.advertise("/goal_pose", schema_name="geometry_msgs/msg/PoseStamped")
        await c.publish(gid, pose_stamped(1.0, 0.0, 0.0, frame="map"))
        await c.publish(999, b'{"linear": {"x": 0.3}}')  # never advertised
        expected = ("finite number", "valid number", "linear.y: must be 0", "Invalid JSON",
                    "message too large", "encoding 'cdr' is not accepted",
                    "topic '/motors' is not accepted", "goals are taken in odom",
                    "Unknown channel ID: 999")
        for text in expected:
            await c.wait_for(lambda t=text: any(t in s for s in c.status_texts()),
                             what=f"status {text!r}")
        mine = [s for s in c.status_texts() if not s.startswith("Unknown channel")]
        assert all(s.startswith("client ") for s in mine), mine
        # The daemon's log lines come as foxglove.Log: the refusals are there too.
        def logged_refusal() -> bool:
            return any("rejected" in Log.FromString(m.payload).message
                       and Log.FromString(m.payload).level == 3  # WARNING
                       for m in c.received("/log"))

        await c.wait_for(logged_refusal, what="a refusal on /log")
        await c.wait_for(lambda: c.received("/status"), what="/status")
        status = json.loads(c.received("/status")[-1].payload)
        assert status["errors"]["rejected_total"] >= 1
        # The server goes on serving: this client still receives odom.
        await c.subscribe("/odom")
        await c.wait_for(lambda: len(c.received("/odom")) >= 3, what="odom after refusals")

    live.run(body)
    refusals = [e for e in live.bus.events_since(t0, "rejected")
                if (e.get("data") or {}).get("source") == "foxglove"]
    assert len(refusals) >= 5, refusals
    assert all(e["text"].count("client ") >= 1 for e in refusals)
    # Nothing reached the motors: every tick since then drove zero PWM, the robot stood still.
    wheels = live.bus.rec["wheels"].since(t0)
    assert wheels and all(w["left"]["pwm"] == 0 and w["right"]["pwm"] == 0 for w in wheels)
    assert all(o["mode"] in STILL for o in live.bus.rec["odom"].since(t0))
    # The first status since t0 may predate some refusals (1 Hz): one soon counts them all.
    wait_for(lambda: any(s["errors"]["rejected_total"] >= 5
                         for s in live.bus.rec["status"].since(t0)), 5)


def test_a_stalled_client_loses_messages_not_ticks(live: Live) -> None:
    """One client stops reading for 10 s (4 KiB receive buffer: its TCP window closes);
    another reads on. The daemon misses no tick and the reader gets every tick's odom."""
    before = live.bus.rec["status"].latest()["loop"]

    async def main() -> None:
        reader = await connect(live.url)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", live.port))
        import websockets

        stalled = await websockets.connect(live.url, sock=sock,
                                           subprotocols=["foxglove.sdk.v1"], max_queue=1)
        try:
            channels: dict[str, Any] = {}
            while "/scene" not in channels:
                msg = json.loads(await stalled.recv())
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            await stalled.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())]}))
            await reader.subscribe("/odom")
            await reader.wait_for(lambda: reader.received("/odom"), what="odom")
            first = json.loads(reader.received("/odom")[0].payload)["tick"]
            await asyncio.sleep(10.0)  # the stalled client reads nothing meanwhile
            ticks = [json.loads(m.payload)["tick"] for m in reader.received("/odom")]
            assert ticks == list(range(first, first + len(ticks)))  # none missing
            assert len(ticks) >= 50
        finally:
            await stalled.close()
            await reader.close()

    asyncio.run(main())
    after = wait_for(lambda: live.bus.rec["status"].latest()["loop"]["ticks"]
                     > before["ticks"] + 100 and live.bus.rec["status"].latest()["loop"], 10)
    assert after["missed"] == before["missed"]


def test_layout_names_only_served_and_logged_topics(live: Live) -> None:
    layout = json.loads((Path(__file__).parents[2] / "docs/foxglove/robotd.json").read_text())
    shown, published, services = layout_topics(layout)
    assert {"/scene", "/tf", "/wheels", "/status", "/log"} <= shown
    assert published == {"/cmd_vel", "/goal_pose", "/goal_point"}
    assert published <= set(inputs.CONTROL_TOPICS)

    async def body(c: FoxgloveClient) -> None:
        assert shown <= set(c.channels), shown - set(c.channels)
        assert services <= set(c.services)

    live.run(body)
    # The same layout opens a log of this run: every shown topic but the live-only ones (a
    # topic's channel is in the file once its first chunk is: within a second of its first
    # record; /status is logged at 1 Hz).
    wanted = shown - LIVE_ONLY
    wait_for(lambda: wanted <= logged_topics(live.daemon.log_dir), 10)
    logged = logged_topics(live.daemon.log_dir)
    assert wanted <= logged, wanted - logged


def layout_topics(layout: dict[str, Any]) -> tuple[set[str], set[str], set[str]]:
    shown: set[str] = set()
    published: set[str] = set()
    services: set[str] = set()
    for panel_id, cfg in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "3D":
            shown |= set(cfg.get("topics", {}))
            pub = cfg.get("publish", {})
            published |= {pub["poseTopic"], pub["pointTopic"]}
        elif kind == "Teleop":
            published.add(cfg["topic"])
        elif kind == "Plot":
            shown |= {p["value"].split(".")[0] for p in cfg["paths"]}
        elif kind == "RawMessages":
            shown.add(cfg["topicPath"].split(".")[0])
        elif kind == "RosOut":
            shown.add(cfg["topicToRender"])
        elif kind == "CallService":
            services.add(cfg["serviceName"])
        elif kind != "Parameters":
            raise AssertionError(f"panel {panel_id}: not checked by this test")
    return shown, published, services


def logged_topics(log_dir: Path) -> set[str]:
    topics: set[str] = set()
    for path in log_dir.iterdir():
        if not path.name.endswith((".mcap", ".mcap.active")):
            continue
        with path.open("rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Channel):
                        topics.add(record.topic)
            except Exception:  # an active file ends mid-chunk; its channels so far count
                pass
    return topics


def test_estop_service_latches_and_a_twist_then_does_not_move(live: Live) -> None:
    live.wait_still()

    async def body(c: FoxgloveClient) -> None:
        answer = await c.call("estop", b'{"reason": "test e-stop"}')
        assert answer.ok and json.loads(answer.payload)["accepted"] is True
        await asyncio.sleep(0.3)
        t0 = time.monotonic()
        cid = await c.advertise("/cmd_vel")
        for _ in range(10):
            await c.publish(cid, twist(0.3, 0.0))
            await asyncio.sleep(0.1)
        await c.wait_for(lambda: any("/cmd_vel" in s and "latch" in s.lower()
                                     for s in c.status_texts()), what="latched refusal")
        odoms = live.bus.rec["odom"].since(t0)
        assert odoms and all(abs(o["v"]) < 1e-3 for o in odoms)
        wheels = live.bus.rec["wheels"].since(t0)
        assert all(w["left"]["pwm"] == 0 and w["right"]["pwm"] == 0 for w in wheels)
        status = wait_for(lambda: next(iter(live.bus.rec["status"].since(t0)), None), 5)
        assert status["estop"]["latched"] and status["estop"]["source"] == "foxglove"
        bad = await c.call("release", b'{"reason": 5}')
        assert not bad.ok and "reason" in bad.message
        assert (await c.call("release", b"{}")).ok
        await c.wait_for(lambda: not live.bus.rec["status"].latest()["estop"]["latched"],
                         what="latch released")

    live.run(body)
