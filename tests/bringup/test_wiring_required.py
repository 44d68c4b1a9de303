"""[safety] require_wiring_check: a real robotd --sim refuses motion, naming why, until a wiring
check passed on its port with its wiring; the pass survives a restart on the same port."""

from __future__ import annotations

import json
import queue
import time
from pathlib import Path
from typing import Any

from robotd.core.params import Geometry
from robotd.core.tick_io import Event, TickOutput, TuneStatus, WheelOutput
from robotd.core.wiring_gate import WiringGate
from tests.bringup.live import NAME, robotctl, robotd, session


def goal_answer(endpoint: str) -> dict[str, Any]:
    """Send a goal; the event that answers it (goal_accepted, or rejected with the reason)."""
    events: queue.Queue[dict[str, Any]] = queue.Queue()
    with session(endpoint) as s:
        sub = s.declare_subscriber(f"robot/{NAME}/events",
                                   lambda m: events.put(json.loads(m.payload.to_bytes())))
        time.sleep(0.3)  # the subscription reaches the daemon before the goal
        s.put(f"robot/{NAME}/goal", json.dumps({"x": 0.05, "y": 0.0}))
        deadline = time.monotonic() + 5
        try:
            while time.monotonic() < deadline:
                try:
                    ev = events.get(timeout=0.2)
                except queue.Empty:
                    continue
                if ev["kind"] in ("goal_accepted", "rejected"):
                    return ev
        finally:
            sub.undeclare()
            s.put(f"robot/{NAME}/stop", "{}")
    raise AssertionError("no answer to the goal")


def test_motion_refused_until_a_check_passed_on_this_port(tmp_path: Path) -> None:
    base = (f"[safety]\nrequire_wiring_check = true\n[simulation]\n"
            f"link_path = \"{tmp_path / 'robot-base'}\"\nswap_encoders = true\n")
    with robotd(tmp_path, base) as endpoint:
        refused = goal_answer(endpoint)
        failed = robotctl(endpoint, "check", "--truth")
        still = goal_answer(endpoint)
    assert refused["kind"] == "rejected" and "no wiring check has passed on" in refused["text"]
    assert "robotctl check" in refused["text"]
    assert failed.returncode == 1 and still["kind"] == "rejected"
    fixed = "[controller.geometry]\nswap_encoders = true\n" + base
    with robotd(tmp_path, fixed) as endpoint:
        assert goal_answer(endpoint)["kind"] == "rejected"
        locked = json.loads(robotctl(endpoint, "status", "--json").stdout)["status"]
        passed = robotctl(endpoint, "check", "--truth")
        accepted = goal_answer(endpoint)
        unlocked = json.loads(robotctl(endpoint, "status", "--json").stdout)["status"]
    # status says why motion is refused, and when no more (check reads it after its spins)
    assert "no wiring check has passed on" in locked["motion_lock"]
    assert unlocked["motion_lock"] is None
    assert passed.returncode == 0, passed.stdout + passed.stderr
    assert accepted["kind"] == "goal_accepted"
    with robotd(tmp_path, fixed) as endpoint:  # same port, same wiring: no new check
        assert goal_answer(endpoint)["kind"] == "goal_accepted"
    other = fixed.replace("robot-base", "other-base")
    with robotd(tmp_path, other) as endpoint:  # another port: check again
        assert goal_answer(endpoint)["kind"] == "rejected"


def _out(counts: tuple[int, int], tune: TuneStatus | None, *events: Event) -> TickOutput:
    def wheel(c: int) -> WheelOutput:
        return WheelOutput(c, 0.0, 0.0)
    return TickOutput(now=0.0, pwm_left=0, pwm_right=0, mode="tuning", x=0.0, y=0.0, theta=0.0,
                      v=0.0, w=0.0, cmd_v=0.0, cmd_w=0.0, limited_v=0.0, limited_w=0.0,
                      left=wheel(counts[0]), right=wheel(counts[1]), events=events, goal=None,
                      dt=0.1, tune=tune)


def _spin(side: str) -> TuneStatus:
    return TuneStatus(experiment="spin", wheel=side, phase="spin", target=8.0, amplitude=60.0,
                      duration=0.5, elapsed=0.0, kp=None, bias=None, relay=0)


def test_gate_needs_both_wheels_forward_and_forgets_on_a_wiring_change() -> None:
    gate = WiringGate(Geometry())
    assert not gate.observe(_out((0, 0), _spin("left")))
    assert not gate.observe(_out((100, 0), None, Event("tune_done", "spin left: duration")))
    assert gate.passed_sides == {"left": True}
    gate.observe(_out((100, 0), _spin("right")))
    # the right spin moved the left count: swapped encoders, no pass
    gate.observe(_out((190, 0), None, Event("tune_done", "spin right: duration")))
    assert not gate.passed
    gate.observe(_out((190, 0), _spin("right")))
    assert gate.observe(_out((190, 95), None, Event("tune_done", "spin right: duration")))
    gate.set_geometry(Geometry(radius=0.04))  # not a wiring key: the pass holds
    assert gate.passed
    gate.set_geometry(Geometry(swap_motors=True))
    assert not gate.passed
    gate.observe(_out((0, 0), _spin("left")))
    gate.observe(_out((-90, 0), None, Event("tune_done", "spin left: duration")))
    assert gate.passed_sides == {"left": False}


def test_a_check_robotd_did_not_count_is_no_ok(monkeypatch: Any, capsys: Any) -> None:
    """Near the dead band a spin could pass robotctl's reading (counts until the wheel
    settled) and not robotd's (counts while the spin ran): "wiring OK", exit 0, and motion
    still refused."""
    import argparse

    from robotctl import cmd_check, cmd_live
    from robotctl.wiring import Seen, Spin

    lock = "no wiring check has passed on /dev/ttyACM0 with this wiring: run robotctl check"

    class Quiet:
        def __init__(self, *a: Any) -> None: ...
        def __enter__(self) -> Quiet: return self
        def __exit__(self, *a: Any) -> None: ...

    spins = iter([Spin("left", (20, 0), Seen("left", 1)), Spin("right", (0, 20), Seen("right", 1))])
    monkeypatch.setattr(cmd_check, "open_session", Quiet)
    monkeypatch.setattr(cmd_check, "Watch", Quiet)
    monkeypatch.setattr(cmd_check, "require_alive", lambda *a: None)
    monkeypatch.setattr(cmd_check, "refuse_while_driving", lambda *a: None)
    monkeypatch.setattr(cmd_check, "query_config", lambda *a: {"config": {"controller": {
        "geometry": {"counts_per_rev_left": 374, "counts_per_rev_right": 374}}}})
    monkeypatch.setattr(cmd_check, "_measure", lambda *a: next(spins))
    monkeypatch.setattr(cmd_live, "fetch_status", lambda *a: {"motion_lock": lock})
    args = argparse.Namespace(truth=False, json=False, name=NAME, max_speed=8.0)
    assert cmd_check.cmd_check(args) == 1
    out = capsys.readouterr().out
    assert "FAULT: not counted by robotd" in out and "raise --pwm or --duration" in out
