"""The daemon end to end: a subprocess on a simulated base (pty), driven over Zenoh.

One daemon serves the whole module (start-up costs ~1 s); each test starts from wherever the
previous one left the robot and measures displacements, so the order does not matter for
correctness, only for speed. Ground truth is the simulator's own pose.

Tolerances (default controller, no encoder noise, 374 counts/rev, r = 33 mm):
- odometry vs ground truth: 5 mm + 2 % of the distance (encoder quantisation is 0.55 mm);
- 0.2 m/s for 2 s: 0.40 m +-15 % (the 1 m/s^2 ramp loses 2 cm; coasting after stop adds ~1 cm);
- goals: within 5 cm of the goal in ground truth (the law's own tolerance is 2 cm).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from robotd.output_messages import Event, Odom, Status, Wheels
from robotd.sim import SimBase
from robotd.sim.device import FIRMWARE_VERSION
from tests.daemon_harness import Robotd, wait_for

from .harness import Client, running_daemon


@pytest.fixture(scope="module")
def robot(
    sim: SimBase, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Robotd, Client]]:
    with running_daemon(tmp_path_factory.mktemp("daemon"), sim.path, name="t1") as pair:
        yield pair


def _truth(sim: SimBase) -> tuple[float, float, float]:
    p = sim.snapshot().state.pose
    return p.x, p.y, p.theta


def _odom(client: Client) -> tuple[float, float, float]:
    o = client.rec["odom"].latest()
    return o["x"], o["y"], o["theta"]


def _settle(client: Client, sim: SimBase) -> None:
    """Stop and wait until the wheels are at rest in truth and in odometry."""
    client.put("stop", b"")
    client.wait_mode("stop")
    wait_for(lambda: sim.snapshot().pwm == (0, 0))
    wait_for(lambda: all(abs(s.speed) < 1e-3 for s in (sim.snapshot().state.left,
                                                        sim.snapshot().state.right)))
    client.wait_ticks(2)  # two more ticks: odometry has the final counts


def _delta(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float]:
    """(distance along the start heading, heading change) from pose a to pose b."""
    along = (b[0] - a[0]) * math.cos(a[2]) + (b[1] - a[1]) * math.sin(a[2])
    return along, math.remainder(b[2] - a[2], 2 * math.pi)


def test_alive_and_status(robot: tuple[Robotd, Client]) -> None:
    daemon, client = robot
    assert client.alive()
    status = wait_for(lambda: client.rec["status"].latest())
    assert status["name"] == "t1"
    assert status["link"]["state"] == "up"
    assert status["firmware"] == ".".join(map(str, FIRMWARE_VERSION))
    assert status["loop"]["period"] == 0.1
    assert status["loop"]["ticks"] > 0
    assert set(status["loop"]["lateness"]) == {"p50_ms", "p99_ms", "max_ms"}
    assert status["log"]["state"] == "ok"
    assert "listening on " + daemon.endpoint in daemon.stderr()


def test_published_payloads_match_their_models(robot: tuple[Robotd, Client]) -> None:
    _, client = robot
    wait_for(lambda: all(len(client.rec[k]) for k in ("odom", "wheels", "status")))
    for key, model in (("odom", Odom), ("wheels", Wheels), ("status", Status)):
        model.model_validate(client.rec[key].latest())
    assert client.rec["status"].latest()["sim"] is False  # --port, not --sim
    t = time.monotonic()
    client.put("cmd_vel", b"{")
    Event.model_validate(client.wait_event("rejected", after=t))


def test_forward_0_2_m_s_for_2_s(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    truth0, odom0 = _truth(sim), _odom(client)
    client.drive(0.2, 0.0, 2.0)
    moving = client.rec["odom"].latest()
    assert moving["mode"] == "velocity"
    assert moving["v"] == pytest.approx(0.2, abs=0.03)
    _settle(client, sim)
    along, turn = _delta(truth0, _truth(sim))
    assert along == pytest.approx(0.40, rel=0.15)
    assert abs(turn) < 0.02
    odom_along, odom_turn = _delta(odom0, _odom(client))
    assert odom_along == pytest.approx(along, abs=0.005 + 0.02 * along)
    assert odom_turn == pytest.approx(turn, abs=0.01)


def test_turn_in_place(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    truth0, odom0 = _truth(sim), _odom(client)
    client.drive(0.0, 1.0, 1.5)
    _settle(client, sim)
    truth1 = _truth(sim)
    _, turn = _delta(truth0, truth1)
    assert turn == pytest.approx(1.5, rel=0.2)
    assert math.hypot(truth1[0] - truth0[0], truth1[1] - truth0[1]) < 0.01
    _, odom_turn = _delta(odom0, _odom(client))
    assert odom_turn == pytest.approx(turn, abs=0.03)


def test_deadman_stops_the_wheels(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    t = time.monotonic()
    client.put("cmd_vel", {"linear": 0.15, "angular": 0.0})  # once, then silence
    client.wait_event("cmd_timeout", after=t, timeout=5.0)
    odoms = client.rec["odom"].since(t)
    moving = [o["tick"] for o in odoms if o["mode"] == "velocity"]
    assert moving, "the single cmd_vel was never obeyed"
    # Deadman 0.5 s at T = 0.1 s: at most 6 ticks in velocity mode (5 + the arrival tick).
    assert len(moving) <= 6
    after = client.wait_mode("idle")
    assert after["limited_v"] == 0.0 or after["limited_v"] < 0.15
    wait_for(lambda: sim.snapshot().pwm == (0, 0), timeout=3.0)
    # What the daemon says arrives a little after what it did (the sim has it first).
    wait_for(lambda: (w := client.rec["wheels"].latest())["left"]["pwm"] == 0
             and w["right"]["pwm"] == 0, timeout=3.0)


def test_goal_reached(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    x, y, theta = _odom(client)
    tx, ty = _truth(sim)[:2]
    gx, gy = x + 0.3 * math.cos(theta), y + 0.3 * math.sin(theta)
    t = time.monotonic()
    client.put("goal", {"x": gx, "y": gy, "theta": theta})
    client.wait_event("goal_accepted", after=t)
    reached = client.wait_event("goal_reached", after=t, timeout=15.0)
    assert "x=" in reached["text"]
    client.wait_mode("idle")
    wait_for(lambda: sim.snapshot().pwm == (0, 0), timeout=3.0)
    client.wait_ticks(3)
    ox, oy, otheta = _odom(client)
    assert math.hypot(ox - gx, oy - gy) < 0.03
    assert abs(math.remainder(otheta - theta, 2 * math.pi)) < 0.1
    # Ground truth moved the same 0.3 m (odometry and truth share the start, not the frame).
    tx1, ty1 = _truth(sim)[:2]
    assert math.hypot(tx1 - tx, ty1 - ty) == pytest.approx(0.3, abs=0.05)


def test_stop_beats_goal_and_velocity(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    x, y, theta = _odom(client)
    t = time.monotonic()
    client.put("goal", {"x": x + 2 * math.cos(theta), "y": y + 2 * math.sin(theta)})
    client.wait_mode("goal")
    client.wait_ticks(3)
    client.put("stop", b"\xff not even json")  # any payload means stop
    client.wait_mode("stop")
    assert client.wait_event("goal_aborted", after=t)
    wait_for(lambda: sim.snapshot().pwm == (0, 0), timeout=2.0)
    client.wait_ticks(5)  # held: nothing new was commanded
    assert client.rec["odom"].latest()["mode"] == "stop"
    assert sim.snapshot().pwm == (0, 0)
    # The same from velocity mode.
    client.put("cmd_vel", {"linear": 0.2, "angular": 0.0})
    client.wait_mode("velocity")
    client.put("stop", b"")
    client.wait_mode("stop")
    wait_for(lambda: sim.snapshot().pwm == (0, 0), timeout=2.0)


def test_gain_change_takes_effect_without_a_jump(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    _settle(client, sim)
    ok, before = client.config()
    assert ok
    done = threading.Event()

    def drive() -> None:  # cmd_vel at 20 Hz (the deadman wants one within 0.5 s) until done
        while not done.wait(0.05):
            client.put("cmd_vel", {"linear": 0.2, "angular": 0.0})

    driver = threading.Thread(target=drive)
    driver.start()
    try:
        def steady() -> bool:
            recent = client.rec["wheels"].snapshot()[-5:]
            return len(recent) == 5 and all(
                w[side]["target"] > 5.0
                and abs(w[side]["measured"] - w[side]["target"]) < 0.1 * w[side]["target"]
                for _, w in recent for side in ("left", "right"))

        wait_for(steady, timeout=10.0)
        t = time.monotonic()
        change = {"controller": {"pid_left": {"kp": 9.0, "ki": 60.0},
                                 "pid_right": {"kp": 9.0, "ki": 60.0}}}
        ok, reply = client.config(change)
        applied = client.wait_event("config_applied", after=t)
        client.wait_ticks(3)  # still driving after the change
    finally:
        done.set()
        driver.join()
    assert ok, reply
    assert reply["revision"] == before["revision"] + 1
    assert reply["config"]["controller"]["pid_left"]["kp"] == 9.0
    assert reply["config"]["controller"]["pid_right"]["ki"] == 60.0
    assert reply["config"]["controller"]["pid_left"]["ff_velocity"] == 11.0  # kept
    _settle(client, sim)
    # The tick that applied the change: the last wheels message stamped before the event.
    wheels = client.rec["wheels"].since(t - 1.5)
    i = max(k for k, w in enumerate(wheels) if w["stamp"] <= applied["stamp"])
    steps = [abs(wheels[k][side]["pwm"] - wheels[k - 1][side]["pwm"])
             for k in range(i - 3, i + 2) for side in ("left", "right")]
    assert max(steps) <= 12, steps
    # ... and the new gains are live: still tracking the target after the change.
    assert wheels[i + 1]["left"]["measured"] == pytest.approx(wheels[i]["left"]["target"],
                                                              rel=0.15)
    ok, now = client.config()
    assert ok and now["config"]["controller"]["pid_left"]["kp"] == 9.0
    assert now["revision"] == reply["revision"]


BAD_INPUTS = [
    ("cmd_vel", b"", "empty payload"),
    ("cmd_vel", b"{nope", "Invalid JSON"),
    ("cmd_vel", b"[0.2, 0]", "object"),
    ("cmd_vel", b'{"linear": 0.2}', "angular: Field required"),
    ("cmd_vel", b'{"linear": "0.2", "angular": 0}', "linear: Input should be a valid number"),
    ("cmd_vel", b'{"linear": NaN, "angular": 0}', "linear: Input should be a finite number"),
    ("cmd_vel", b'{"linear": 0.2, "angular": Infinity}', "angular: Input should be a finite"),
    ("cmd_vel", b'{"linear": 0.2, "angular": 0, "turbo": 1}', "turbo: unknown key"),
    ("cmd_vel", b'{"linear": 0.2, "angular": 0, "p": "' + b"x" * 70_000 + b'"}', "too large"),
    ("goal", b'{"x": 1}', "y: Field required"),
    ("goal", b'{"x": 1, "y": -Infinity}', "y: Input should be a finite number"),
    ("goal", b'{"x": 1, "y": 1, "theta": "north"}', "theta: Input should be a valid number"),
    ("goal", b"null", "object"),
    ("tune", b'{"wheel": "middle", "experiment": "relay", "target": 8, "amplitude": 60, '
             b'"duration": 1}', "wheel"),
    ("tune", b'{"wheel": "left", "experiment": "relay", "target": 8, "amplitude": 60, '
             b'"duration": NaN}', "duration: Input should be a finite number"),
]


def test_every_bad_payload_is_answered_and_changes_nothing(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    _settle(client, sim)
    # Rejection events are rate-limited per key in the daemon's own (wall) time: a budget
    # refills after 1 s, whatever the load, so this wait is exact, not a guess.
    time.sleep(1.1)
    before = wait_for(lambda: client.rec["status"].latest())["errors"]["rejected"]
    pwm_changes = len(sim.pwm_history())
    t = time.monotonic()
    for key, payload, _ in BAD_INPUTS:
        # A burst with a 70 kB sample in it: with both cores busy Zenoh's default (drop when
        # the queue is full) may drop one here, in the test's client, before the daemon sees it.
        client.session.put(client.prefix + key, payload,
                           congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: len(client.events_since(t, "rejected")) >= len(BAD_INPUTS), timeout=5.0)
    rejected = client.events_since(t, "rejected")
    for key, _, reason in BAD_INPUTS:
        assert any(e["key"] == key and reason in e["text"] for e in rejected), (key, reason)
    client.wait_ticks(5)
    assert len(sim.pwm_history()) == pwm_changes  # the motors never moved
    assert sim.snapshot().pwm == (0, 0)
    assert all(o["mode"] == "stop" for o in client.rec["odom"].since(t))

    def counted() -> bool:
        now = client.rec["status"].latest()["errors"]["rejected"]
        return all(now.get(k, 0) - before.get(k, 0) == sum(1 for b in BAD_INPUTS if b[0] == k)
                   for k in ("cmd_vel", "goal", "tune"))

    wait_for(counted, timeout=3.0)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"{broken", "Invalid JSON"),
        (b'{"controller": {"pid_left": {"kp": NaN}}}', "controller.pid_left.kp: Input should be"),
        (b'{"controller": {"pid_left": {"kp": "high"}}}', "controller.pid_left.kp"),
        (b'{"controller": {"pid_left": {"kq": 1}}}', "controller.pid_left.kq: unknown key"),
        (b'{"controller": {"limits": {"linear": {"max_velocty": 1}}}}', "max_velocty"),
        (b'{"controller": {"period": 0.05}}', "cannot change at run time"),
        (b'{"controller": {"pid_left": {"output_min": 10, "output_max": 5}}}', "output_min"),
        (b'{"gains": {}}', "gains: unknown key"),
        (b'{"controller": {}}', "nothing to change"),
    ],
)
def test_bad_config_changes_are_refused(
    robot: tuple[Robotd, Client], payload: bytes, reason: str
) -> None:
    _, client = robot
    _, before = client.config()
    ok_change, reply = client.config(payload)
    assert not ok_change
    assert reason in reply["error"]
    _, after = client.config()
    assert after == before


def test_limited_not_refused(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    t = time.monotonic()
    client.drive(5.0, 0.0, 0.8)  # ten times the 0.5 m/s limit
    odoms = [o for o in client.rec["odom"].since(t) if o["mode"] == "velocity"]
    assert odoms and all(o["cmd_v"] == 5.0 for o in odoms)
    assert all(o["limited_v"] <= 0.5 for o in odoms)
    assert any(o["limited_v"] > 0.3 for o in odoms)  # ramping up at 1 m/s^2
    assert client.wait_event("limited", after=t)["key"] == "cmd_vel"
    _settle(client, sim)


def test_tuning_experiment_runs_and_ends(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    t = time.monotonic()
    client.put("tune", {"wheel": "left", "experiment": "relay", "target": 8.0,
                        "amplitude": 60, "duration": 1.0})
    client.wait_event("tune_started", after=t)
    client.wait_mode("tuning")
    client.wait_event("tune_done", after=t, timeout=5.0)
    tuning = [w for w in client.rec["wheels"].since(t) if w.get("tune")]
    assert tuning and all(w["tune"]["wheel"] == "left" for w in tuning)
    assert all(w["right"]["target"] == 0.0 for w in tuning)  # the other wheel is held
    assert max(abs(w["left"]["pwm"]) for w in tuning) > 0
    _settle(client, sim)


def test_unplug_link_down_then_replug(robot: tuple[Robotd, Client], sim: SimBase) -> None:
    _, client = robot
    _settle(client, sim)
    client.put("cmd_vel", {"linear": 0.0, "angular": 0.0})  # leave "stop" (stop is held)
    client.wait_mode("velocity")
    client.wait_mode("idle", timeout=3.0)
    t = time.monotonic()
    sim.unplug()
    down = client.wait_mode("link_down", timeout=5.0)
    assert down["limited_v"] == 0.0
    client.wait_event("link_down", after=t)
    # The wheels of that same tick (published just after its odom).
    wheels = wait_for(lambda: next((w for w in client.rec["wheels"].since(t)
                                    if w["tick"] >= down["tick"]), None))
    assert (wheels["left"]["pwm"], wheels["right"]["pwm"]) == (0, 0)
    client.put("cmd_vel", {"linear": 0.2, "angular": 0.0})  # ignored while down
    client.wait_ticks(3)
    assert client.rec["odom"].latest()["mode"] == "link_down"
    assert client.rec["wheels"].latest()["left"]["pwm"] == 0
    wait_for(lambda: client.rec["status"].latest()["link"]["state"] != "up", timeout=3.0)
    t = time.monotonic()
    sim.replug()
    client.wait_event("link_up", after=t, timeout=10.0)
    client.wait_mode("idle", timeout=3.0)
    truth0 = _truth(sim)
    client.drive(0.2, 0.0, 1.0)
    _settle(client, sim)
    assert _delta(truth0, _truth(sim))[0] > 0.1  # drives again
