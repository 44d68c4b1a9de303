"""robotd end to end on a ROS 2 graph: a real daemon (zenoh 1.10) on a simulated base, with
``--ros2`` pointing at a router configured as rmw_zenohd (zenoh 1.6.2), and an emulated ROS
node (zenoh 1.6.2) that reaches robotd only through that router. robotd's native bus listens
on another port; a native client checks what the ROS side sees against it.

Tolerances: odometry on /odom equals the native odom of the same tick (same stamp) to 1e-9;
a goal ends within 5 cm of the target in ground truth (the law's own tolerance is 2 cm).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from robotd.ros2 import types as rt
from robotd.sim import SimBase
from tests.daemon.harness import Client, running_daemon
from tests.daemon_harness import Robotd, wait_for

from .harness import RosNode, Router

TIMEOUT = 20.0


@pytest.fixture(scope="module")
def router(side_python: Path) -> Iterator[Router]:
    from tests.conftest import pick_free_port

    r = Router(side_python, pick_free_port())
    try:
        yield r
    finally:
        r.kill()


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimBase]:
    base = SimBase(link_path=tmp_path_factory.mktemp("sim") / "robot-base").start()
    try:
        yield base
    finally:
        base.close()


@pytest.fixture(scope="module")
def robot(sim: SimBase, router: Router,
          tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Robotd, Client]]:
    with running_daemon(tmp_path_factory.mktemp("daemon"), sim.path, "--ros2",
                        router.endpoint, name="r1") as pair:
        yield pair


@pytest.fixture(scope="module")
def node(side_python: Path, router: Router,
         robot: tuple[Robotd, Client]) -> Iterator[RosNode]:
    n = RosNode(side_python, router.endpoint)
    try:
        wait_for(lambda: n.subscriptions("/cmd_vel") and n.stats("/odom").get("count"), TIMEOUT)
        yield n
    finally:
        n.kill()


def _truth(sim: SimBase) -> tuple[float, float, float]:
    p = sim.snapshot().state.pose
    return p.x, p.y, p.theta


def _yaw(q: dict[str, float]) -> float:
    return math.atan2(2 * (q["w"] * q["z"] + q["x"] * q["y"]), 1 - 2 * (q["y"] ** 2 + q["z"] ** 2))


def _settle(client: Client) -> None:
    """Stop, at rest, and two ticks past the stop (a command sent now is not in its tick)."""
    client.put("stop", b"")
    tick = client.rec["odom"].latest()["tick"]
    client.wait_mode("stop")
    wait_for(lambda: abs(client.rec["odom"].latest()["v"]) < 1e-3
             and client.rec["odom"].latest()["tick"] > tick + 2, 5.0)


def test_graph_has_robotd_with_types_and_hashes(node: RosNode) -> None:
    graph = node.request("graph")
    assert any(n["node"] == "robotd" for n in graph["nodes"])
    published = {p["topic"]: (p["type"], p["hash"]) for p in graph["publishers"]
                 if p["node"] == "robotd"}
    for topic, type_name in (("/odom", rt.ODOMETRY), ("/tf", rt.TF_MESSAGE),
                             ("/joint_states", rt.JOINT_STATE),
                             ("/diagnostics", rt.DIAGNOSTIC_ARRAY)):
        assert published[topic] == (type_name, rt.STORE.hash_rihs01(type_name))
    subscribed = {s["topic"]: s["type"] for s in graph["subscriptions"] if s["node"] == "robotd"}
    assert subscribed == {"/cmd_vel": rt.TWIST, "/goal_pose": rt.POSE_STAMPED}
    for topic in ("/odom", "/tf", "/joint_states"):
        stats = wait_for(lambda t=topic: node.stats(t).get("count", 0) > 3 and node.stats(t),
                         TIMEOUT)
        assert stats["no_attachment"] == 0 and stats["bad_gid"] == 0
        assert stats["decode_errors"] == 0
    diagnostics = wait_for(lambda: node.stats("/diagnostics").get("last"), TIMEOUT)
    assert diagnostics[-1]["msg"]["status"][0]["hardware_id"] == "r1"


def test_odometry_matches_native_odom(robot: tuple[Robotd, Client],
                                      node: RosNode) -> None:
    _, client = robot
    # Something non-trivial to compare; driven from ROS (robotctl's zenoh source has a higher
    # priority and would hold control for a deadman period after its last command).
    twist = node.request("advertise", topic="/cmd_vel", type=rt.TWIST)["id"]
    node.request("publish", id=twist, msg={"linear": {"x": 0.15}, "angular": {"z": 0.5}},
                 count=20, interval=0.05)
    ros = node.stats("/odom")["last"]
    native = {round(o["stamp"] * 1e6): o for _, o in client.rec["odom"].snapshot()}
    matched = 0
    for sample in ros:
        msg = sample["msg"]
        stamp = msg["header"]["stamp"]
        key = round((stamp["sec"] * 1_000_000_000 + stamp["nanosec"]) / 1e3)
        o = native.get(key)
        if o is None:
            continue
        matched += 1
        pose = msg["pose"]["pose"]
        assert pose["position"]["x"] == pytest.approx(o["x"], abs=1e-9)
        assert pose["position"]["y"] == pytest.approx(o["y"], abs=1e-9)
        assert _yaw(pose["orientation"]) == pytest.approx(o["theta"], abs=1e-9)
        assert msg["twist"]["twist"]["linear"]["x"] == pytest.approx(o["v"], abs=1e-9)
        assert msg["twist"]["twist"]["angular"]["z"] == pytest.approx(o["w"], abs=1e-9)
    assert matched >= 10
    _settle(client)


def test_twist_moves_the_robot(robot: tuple[Robotd, Client], node: RosNode,
                               sim: SimBase) -> None:
    _, client = robot
    _settle(client)
    x0, y0, th0 = _truth(sim)
    twist = node.request("advertise", topic="/cmd_vel", type=rt.TWIST)["id"]
    node.request("publish", id=twist, msg={"linear": {"x": 0.2}}, count=30, interval=0.05)
    wait_for(lambda: client.rec["odom"].latest()["mode"] != "velocity", 5.0)
    x1, y1, _ = _truth(sim)
    travelled = (x1 - x0) * math.cos(th0) + (y1 - y0) * math.sin(th0)
    assert 0.15 < travelled < 0.45, travelled
    _settle(client)


def test_pose_stamped_reaches_a_goal(robot: tuple[Robotd, Client], node: RosNode,
                                     sim: SimBase) -> None:
    _, client = robot
    _settle(client)
    odom = client.rec["odom"].latest()
    gx = odom["x"] + 0.3 * math.cos(odom["theta"])
    gy = odom["y"] + 0.3 * math.sin(odom["theta"])
    pose = node.request("advertise", topic="/goal_pose", type=rt.POSE_STAMPED)["id"]
    node.request("publish", id=pose, msg={
        "header": {"frame_id": "odom"},
        "pose": {"position": {"x": gx, "y": gy},
                 "orientation": {"z": math.sin(odom["theta"] / 2),
                                 "w": math.cos(odom["theta"] / 2)}}})
    wait_for(lambda: client.rec["odom"].latest()["mode"] == "goal", 5.0)
    wait_for(lambda: client.rec["odom"].latest()["mode"] != "goal", 30.0)
    # The goal is in odom; odometry tracks truth from where the run started (both at the
    # origin), so the truth must end within 5 cm of the goal.
    x, y, _ = _truth(sim)
    assert math.hypot(x - gx, y - gy) < 0.05
    _settle(client)


def _rejected(client: Client, since: float, n: int) -> list[dict[str, Any]]:
    return wait_for(lambda: len(client.events_since(since, "rejected")) >= n
                    and client.events_since(since, "rejected"), TIMEOUT)


def test_bad_samples_are_refused_and_motors_untouched(
    robot: tuple[Robotd, Client], node: RosNode, sim: SimBase
) -> None:
    _, client = robot
    _settle(client)
    before = _truth(sim)
    t0 = time.monotonic()
    twist = node.request("advertise", topic="/cmd_vel", type=rt.TWIST)["id"]
    wrong = node.request("advertise", topic="/cmd_vel", type=rt.TWIST,
                         hash="RIHS01_" + "1" * 64)["id"]
    pose = node.request("advertise", topic="/goal_pose", type=rt.POSE_STAMPED)["id"]
    fast = {"linear": {"x": 0.3}}
    node.request("publish", id=twist, msg=fast, attachment="none")
    node.request("publish", id=wrong, msg=fast)
    node.request("publish", id=twist, raw="0001000001")
    node.request("publish", id=twist, msg={"linear": {"x": float("nan")}})
    node.request("publish", id=pose, msg={"header": {"frame_id": "base_footprint"},
                                          "pose": {"orientation": {"w": 1.0}}})
    events = _rejected(client, t0, 1)
    assert all(e["data"]["source"] == "ros2" for e in events)
    # The port rate-limits the events; the counts in status are exact.
    status = wait_for(lambda: (s := client.rec["status"].latest()) is not None
                      and s["stamp"] > time.time() - 0.5 and s, 5.0)
    errors = wait_for(lambda: sum(
        v for k, v in client.rec["status"].latest()["errors"]["rejected"].items()
        if k in ("/cmd_vel", "/goal_pose")) >= 5 and client.rec["status"].latest(), 5.0)
    assert status and errors
    after = _truth(sim)
    assert math.hypot(after[0] - before[0], after[1] - before[1]) < 1e-3
    assert all(w["left"]["pwm"] == 0 and w["right"]["pwm"] == 0
               for w in client.rec["wheels"].since(t0))


def test_router_restart_resumes(side_python: Path, router: Router, node: RosNode,
                                robot: tuple[Robotd, Client]) -> None:
    port = int(router.endpoint.rsplit(":", 1)[1])
    router.kill()
    wait_for(lambda: not node.publishers("/odom"), TIMEOUT)
    restarted = Router(side_python, port)
    try:
        before = node.stats("/odom")["count"]
        wait_for(lambda: node.stats("/odom")["count"] > before + 3, 5.0)
        assert node.publishers("/odom") and node.subscriptions("/cmd_vel")
    finally:
        restarted.kill()
