"""`robotctl goto --json` prints one JSON document and nothing else on stdout (it had printed
``goal sent to bot: ...`` and ``reached: {...}``); `echo --count` below 1 is wrong usage (it
had exited 0 at once, silently)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest

from tests.conftest import pick_free_port
from tests.daemon_harness import running_robotd, wait_for
from tests.robotctl.test_live_e2e import Robot, _arg


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    with running_robotd(tmp_path_factory.mktemp("robotd")) as daemon:
        yield Robot(daemon)


def _document(proc: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """The one JSON document on stdout (json.loads refuses anything more or less)."""
    doc = json.loads(proc.stdout)
    assert isinstance(doc, dict), proc.stdout
    return doc


def test_goto_json_without_wait(robot: Robot) -> None:
    start = wait_for(robot.at_rest, timeout=20)
    goal = {"x": round(start["x"] + 0.2, 6), "y": round(start["y"], 6)}
    proc = robot.ctl("goto", _arg(goal["x"]), _arg(goal["y"]), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _document(proc) == {"goal": goal, "result": "sent", "event": None}
    assert robot.ctl("stop").returncode == 0


def test_goto_json_wait_reached(robot: Robot) -> None:
    start = wait_for(robot.at_rest, timeout=20)
    proc = robot.ctl("goto", _arg(start["x"] + 0.25), _arg(start["y"]), "--wait",
                     "--timeout", "20", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = _document(proc)
    assert doc["result"] == "reached" and doc["event"]["kind"] == "goal_reached"
    assert doc["goal"]["x"] == pytest.approx(start["x"] + 0.25, abs=1e-6)


def test_goto_json_wait_timeout(robot: Robot) -> None:
    start = wait_for(robot.at_rest, timeout=20)
    proc = robot.ctl("goto", _arg(start["x"] + 3.0), _arg(start["y"]), "--wait",
                     "--timeout", "1", "--json")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert _document(proc)["result"] == "timeout" and "stop sent" in proc.stderr
    wait_for(robot.at_rest, timeout=20)


def test_goto_json_refused(robot: Robot) -> None:
    assert robot.ctl("estop", "json test").returncode == 0
    try:
        proc = robot.ctl("goto", "1", "0", "--json")
    finally:
        assert robot.ctl("release").returncode == 0
    assert proc.returncode == 1
    doc = _document(proc)
    assert doc["result"] == "refused" and doc["event"] is None
    assert "e-stop latched" in doc["error"] and "e-stop latched" in proc.stderr


@pytest.mark.parametrize("count", ["0", "-3", "two"])
def test_echo_count_below_one_is_wrong_usage(count: str) -> None:
    """Refused by argparse before any connection: nothing listens on the port."""
    proc = subprocess.run(
        [sys.executable, "-m", "robotctl", "--connect", f"tcp/127.0.0.1:{pick_free_port()}",
         "echo", "odom", "--count", count], capture_output=True, text=True, timeout=60,
        check=False)
    assert proc.returncode == 2, proc.stderr
    assert "--count" in proc.stderr and proc.stdout == ""


def test_echo_a_key_of_two_chunks(robot: Robot) -> None:
    """`echo sim/truth` (the simulated base's true pose, which bring-up.md tells the user to
    watch) was refused as "not a pattern", though its help offers it."""
    proc = robot.ctl("echo", "sim/truth", "--json", "--count", "1")
    assert proc.returncode == 0, proc.stderr
    assert {"x", "y", "theta"} <= json.loads(proc.stdout).keys()
    wild = robot.ctl("echo", "sim/*", "--count", "1")
    assert wild.returncode == 2 and "no wildcards" in wild.stderr
