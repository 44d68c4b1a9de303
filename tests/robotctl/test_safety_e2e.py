"""The e-stop latch and delivery confirmation, with robotctl against a real `robotd --sim`."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.daemon_harness import running_robotd
from tests.robotctl.test_live_e2e import Robot


@pytest.fixture
def robot(tmp_path: Path) -> Iterator[Robot]:
    with running_robotd(tmp_path) as daemon:
        yield Robot(daemon)


def _status(robot: Robot) -> dict:
    proc = robot.ctl("status", "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)["status"]


def test_latch_discards_and_release_does_not_resume(robot: Robot) -> None:
    drive = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "--connect", robot.endpoint, "cmd-vel", "0.2", "0",
         "--duration", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while robot.odom()["mode"] != "velocity":
            assert time.monotonic() < deadline, "cmd-vel never drove the robot"
        latch = robot.ctl("estop", "test bump")
        assert latch.returncode == 0, latch.stderr
        # the streaming client is told: its commands are refused while latched
        _, err = drive.communicate(timeout=10)
        assert drive.returncode == 1
        assert "e-stop latched by zenoh (test bump)" in err
    finally:
        if drive.poll() is None:
            drive.kill()
            drive.wait()
    status = _status(robot)
    assert status["estop"]["latched"] is True and status["estop"]["reason"] == "test bump"
    assert robot.odom()["mode"] == "stop"
    refused = robot.ctl("cmd-vel", "0.2", "0", "--duration", "1")
    assert refused.returncode == 1 and "e-stop latched" in refused.stderr
    goal = robot.ctl("goto", "1", "0")
    assert goal.returncode == 1 and "e-stop latched" in goal.stderr
    release = robot.ctl("release")
    assert release.returncode == 0, release.stderr
    assert _status(robot)["estop"]["latched"] is False
    for _ in range(5):  # nothing old resumes: the robot waits for a new command
        odom = robot.odom()
        assert odom["mode"] == "stop" and abs(odom["v"]) < 0.01
    again = robot.ctl("cmd-vel", "0.1", "0", "--duration", "1")
    assert again.returncode == 0, again.stderr


def test_cmd_vel_to_a_daemon_killed_mid_command_exits_1(robot: Robot) -> None:
    drive = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "--connect", robot.endpoint, "cmd-vel", "0.1", "0",
         "--duration", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while robot.odom()["mode"] != "velocity":
            assert time.monotonic() < deadline, "cmd-vel never drove the robot"
        robot.daemon.proc.kill()
        _, err = drive.communicate(timeout=15)
    finally:
        if drive.poll() is None:
            drive.kill()
            drive.wait()
    assert drive.returncode == 1
    assert "stopped publishing odometry" in err


def test_start_latched_holds_until_release(tmp_path: Path) -> None:
    config = tmp_path / "robotd.toml"
    config.write_text("[safety]\nstart_latched = true\n")
    with running_robotd(tmp_path, "--config", str(config)) as daemon:
        robot = Robot(daemon)
        estop = _status(robot)["estop"]
        assert estop["latched"] is True and estop["source"] == "config"
        assert robot.ctl("cmd-vel", "0.1", "0", "--duration", "1").returncode == 1
        assert robot.ctl("release", "ready").returncode == 0
        assert robot.ctl("cmd-vel", "0.1", "0", "--duration", "1").returncode == 0
