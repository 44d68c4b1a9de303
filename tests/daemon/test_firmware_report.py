"""The daemon reacting to the firmware's own report, end to end: a robotd subprocess on a
simulated base (pty) whose faults the test controls (garbage on the line, an MCU reboot, a
pulled cable), driven over Zenoh.

Bounds: detection within 5 control ticks (0.5 s of control time at the default 0.1 s period),
counted in ticks the daemon published between the fault and the event; on recovery v at most
the limit (0.5 m/s) and no wheel above 110 % of its target; an MCU reboot at rest moves the
pose by less than 1 mm. The 110 % holds for any start from rest with the wheel PIDs' reference
model set to the simulated motor's time constant (0.07 s, what ``robotctl tune`` fits); with
the default gains (no reference model) every start from rest, a resume included, overshoots by
about 20 %, and the pure controller tests show a resume is no worse than a fresh start.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest

from robotd.sim import SimBase
from tests.daemon_harness import Robotd, wait_for

from .harness import Client, running_daemon

V_LIMIT = 0.5
DETECT_TICKS = 5


@pytest.fixture(scope="module")
def robot(
    sim: SimBase, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Robotd, Client]]:
    with running_daemon(tmp_path_factory.mktemp("daemon"), sim.path, name="fw") as pair:
        yield pair


def _settle(client: Client, sim: SimBase) -> None:
    # Leave "stop" first, so that waiting for it waits for THIS stop (not one in flight later).
    client.put("cmd_vel", {"linear": 0.0, "angular": 0.0})
    client.wait_mode("velocity")
    client.put("stop", b"")
    client.wait_mode("stop")
    wait_for(lambda: sim.snapshot().pwm == (0, 0))
    wait_for(lambda: all(abs(s.speed) < 1e-3 for s in (sim.snapshot().state.left,
                                                        sim.snapshot().state.right)))
    wait_for(lambda: abs(client.rec["odom"].latest()["v"]) < 1e-6)


class Driver:
    """cmd_vel at 20 Hz from a thread while the test does other things."""

    def __init__(self, client: Client, v: float) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(client, v), daemon=True)

    def _run(self, client: Client, v: float) -> None:
        while not self._stop.is_set():
            client.put("cmd_vel", {"linear": v, "angular": 0.0})
            self._stop.wait(0.05)

    def __enter__(self) -> Driver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def _status_link(client: Client) -> dict:
    return client.rec["status"].latest()["link"]


def test_garbage_on_the_line_is_seen_and_the_resume_is_limited(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    _settle(client, sim)
    ok, reply = client.config({"controller": {"pid_left": {"reference_tau": 0.07},
                                              "pid_right": {"reference_tau": 0.07}}})
    assert ok, reply
    try:
        _garbage_then_resume(client, sim)
    finally:
        ok, reply = client.config({"controller": {"pid_left": {"reference_tau": 0.0},
                                                  "pid_right": {"reference_tau": 0.0}}})
        assert ok, reply


def _garbage_then_resume(client: Client, sim: SimBase) -> None:
    with Driver(client, 0.3):
        client.wait_mode("velocity")
        wait_for(lambda: abs(client.rec["odom"].latest()["v"] - 0.3) < 0.02, timeout=10.0)
        t0 = time.monotonic()
        unix0 = time.time()
        sim.set_corruption(1.0, to_device=True)  # every byte to the MCU garbled: 5 s
        event = client.wait_event("firmware_not_applying", after=t0, timeout=5.0)
        ticks = [o for o in client.rec["odom"].since(t0) if unix0 <= o["stamp"] <= event["stamp"]]
        assert len(ticks) <= DETECT_TICKS, f"{len(ticks)} ticks before {event}"
        wait_for(lambda: _status_link(client)["firmware_report"]["applying"] is False,
                 timeout=3.0)
        # Held: PWM 0 from the host, nothing integrates against the undriven motors.
        wait_for(lambda: client.rec["wheels"].latest()["left"]["pwm"] == 0, timeout=2.0)
        time.sleep(max(0.0, t0 + 5.0 - time.monotonic()))  # the 5 s of garbage
        held = client.rec["wheels"].latest()
        assert held["left"]["i"] == 0.0 and held["right"]["i"] == 0.0
        t1 = time.monotonic()
        sim.set_corruption(0.0, to_device=True)
        client.wait_event("firmware_applying", after=t1, timeout=5.0)
        wait_for(lambda: abs(client.rec["odom"].latest()["v"] - 0.3) < 0.02, timeout=10.0)
        time.sleep(1.0)  # and a while at speed
    odoms = client.rec["odom"].since(t1)
    wheels = client.rec["wheels"].since(t1)
    assert odoms and wheels
    assert max(o["v"] for o in odoms) <= V_LIMIT
    assert max(o["limited_v"] for o in odoms) <= V_LIMIT
    for w in wheels:
        for side in ("left", "right"):
            wheel = w[side]
            if wheel["target"] > 0.0:
                assert wheel["measured"] <= 1.1 * wheel["target"], w
    _settle(client, sim)


def test_reboot_at_rest_keeps_the_pose(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    client.drive(0.2, 0.0, 1.0)  # counts well away from 0
    _settle(client, sim)
    before = client.rec["odom"].latest()
    t = time.monotonic()
    sim.reboot()
    client.wait_event("odometry_rebaselined", after=t, timeout=5.0)
    wait_for(lambda: _status_link(client)["firmware_report"]["reboots"] >= 1, timeout=3.0)
    time.sleep(0.5)  # a few ticks on the new counts
    after = client.rec["odom"].latest()
    assert math.hypot(after["x"] - before["x"], after["y"] - before["y"]) < 1e-3
    assert abs(math.remainder(after["theta"] - before["theta"], 2 * math.pi)) < 1e-3


def test_reboot_during_a_goal_aborts_it(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    _settle(client, sim)
    o = client.rec["odom"].latest()
    t = time.monotonic()
    client.put("goal", {"x": o["x"] + 2.0 * math.cos(o["theta"]),
                        "y": o["y"] + 2.0 * math.sin(o["theta"]), "theta": o["theta"]})
    client.wait_event("goal_accepted", after=t)
    wait_for(lambda: client.rec["odom"].latest()["v"] > 0.1, timeout=5.0)
    sim.reboot()
    aborted = client.wait_event("goal_aborted", after=t, timeout=5.0)
    assert "rebooted" in aborted["text"], aborted
    client.wait_mode("idle", timeout=5.0)
    _settle(client, sim)


def test_estop_latch_survives_a_link_drop_and_a_reboot(
    robot: tuple[Robotd, Client], sim: SimBase
) -> None:
    _, client = robot
    _settle(client, sim)
    t = time.monotonic()
    client.put("estop", {"reason": "test latch"})
    client.wait_event("estop", after=t)
    sim.unplug()
    client.wait_event("link_down", after=t, timeout=5.0)  # the mode stays "stop": it ranks higher
    t = time.monotonic()
    sim.replug()
    client.wait_event("link_up", after=t, timeout=10.0)
    sim.reboot()
    client.wait_event("odometry_rebaselined", after=t, timeout=5.0)
    client.put("cmd_vel", {"linear": 0.2, "angular": 0.0})  # refused: latched
    wait_for(lambda: client.rec["status"].since(t + 0.5), timeout=5.0)
    status = client.rec["status"].latest()
    assert status["estop"]["latched"] is True and status["estop"]["reason"] == "test latch"
    time.sleep(0.3)
    assert client.rec["odom"].latest()["mode"] == "stop"
    assert sim.snapshot().pwm == (0, 0)
    t = time.monotonic()
    client.put("release", {"reason": "done"})
    client.wait_event("release", after=t)
