"""Every live robotctl command against a real `robotd --sim` on a free loopback port."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from tests.daemon_harness import Robotd, running_robotd, wait_for


class Robot:
    def __init__(self, daemon: Robotd) -> None:
        self.daemon = daemon
        self.endpoint = daemon.endpoint

    def ctl(self, *argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        return self.daemon.ctl(*argv, timeout=timeout)

    def odom(self) -> dict:
        proc = self.ctl("echo", "odom", "--json", "--count", "1", "--timeout", "5")
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout.splitlines()[-1])

    def at_rest(self) -> dict | None:
        """The odom once the robot stands still, else None."""
        odom = self.odom()
        return odom if abs(odom["v"]) < 0.02 else None

    def mode(self) -> str:
        proc = self.ctl("status", "--json")
        assert proc.returncode == 0, proc.stderr
        return str(json.loads(proc.stdout)["status"]["mode"])


def _arg(value: float) -> str:
    """A coordinate as a command-line argument: fixed-point, as "-1.2e-05" would be taken for
    an option by argparse."""
    return f"{value:.6f}"


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Robot]:
    with running_robotd(tmp_path_factory.mktemp("robotd")) as daemon:
        yield Robot(daemon)


def test_status_text_and_json(robot: Robot) -> None:
    text = robot.ctl("status")
    assert text.returncode == 0, text.stderr
    assert "mode" in text.stdout and "firmware" in text.stdout and "pose" in text.stdout
    data = json.loads(robot.ctl("status", "--json").stdout)
    assert data["status"]["link"]["state"] == "up"
    assert {"x", "y", "theta"} <= set(data["odom"])


def test_list_shows_the_robot(robot: Robot) -> None:
    proc = robot.ctl("list", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [r["name"] for r in rows] == ["bot"]
    assert rows[0]["status"]["mode"]


def test_unknown_robot_name_is_unreachable(robot: Robot) -> None:
    proc = robot.ctl("--name", "nobody", "status")
    assert proc.returncode == 1
    assert "nobody" in proc.stderr


def test_echo_counts_messages(robot: Robot) -> None:
    proc = robot.ctl("echo", "wheels", "--json", "--count", "3", "--timeout", "5")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(lines) == 3


def test_cmd_vel_drives_then_stops(robot: Robot) -> None:
    x0 = robot.odom()["x"]
    proc = robot.ctl("cmd-vel", "0.2", "0", "--duration", "1.5")
    assert proc.returncode == 0, proc.stderr
    # It comes to rest after the zero command.
    odom = wait_for(robot.at_rest, timeout=20)
    assert odom["x"] - x0 > 0.15  # about 0.3 m less the acceleration ramp


def test_gains_set_and_get(robot: Robot) -> None:
    proc = robot.ctl("gains", "set", "left", "kp=7.5", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["left"]["kp"] == 7.5
    got = json.loads(robot.ctl("gains", "get", "--json").stdout)
    assert got["left"]["kp"] == 7.5 and got["right"]["kp"] != 7.5
    refused = robot.ctl("gains", "set", "both", "kp=-1")
    assert refused.returncode == 1 and "refused" in refused.stderr
    assert json.loads(robot.ctl("gains", "get", "--json").stdout)["left"]["kp"] == 7.5


def test_goto_wait_reaches_and_stop_holds(robot: Robot) -> None:
    start = robot.odom()
    proc = robot.ctl(
        "goto", _arg(start["x"] + 0.25), _arg(start["y"]), "--wait", "--timeout", "20", "--json"
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "reached" in proc.stdout
    stop = robot.ctl("stop")
    assert stop.returncode == 0
    assert robot.mode() == "stop"


def test_goto_wait_takes_only_its_own_goals_end(robot: Robot) -> None:
    """A goal sent while another ran: the old one's "preempted by a new goal" abort had ended
    the wait with exit 1, while the new goal drove on and was reached."""
    start = wait_for(robot.at_rest, timeout=20)
    far = robot.ctl("goto", _arg(start["x"] + 3.0), _arg(start["y"]))
    assert far.returncode == 0, far.stderr
    near = robot.ctl("goto", _arg(start["x"] - 0.2), _arg(start["y"]), "--wait", "--timeout", "30")
    assert near.returncode == 0, near.stdout + near.stderr
    assert "reached" in near.stdout and "preempted" not in near.stdout


def test_goto_wait_timeout_stops_the_robot(robot: Robot) -> None:
    """It had said "goal not reached" and left the goal driving."""
    start = wait_for(robot.at_rest, timeout=20)
    proc = robot.ctl("goto", _arg(start["x"] + 3.0), _arg(start["y"]), "--wait", "--timeout", "1")
    assert proc.returncode == 1 and "stop sent" in proc.stdout, proc.stdout + proc.stderr
    wait_for(lambda: robot.mode() == "stop", timeout=5)
    wait_for(robot.at_rest, timeout=20)


def test_status_is_also_a_queryable(robot: Robot) -> None:
    """`robotctl status` asks for it rather than waiting for the 1 Hz publication."""
    import zenoh

    from robotctl.session import make_config

    args = type("Args", (), {"zenoh_config": None, "connect": [robot.endpoint]})()
    session = zenoh.open(make_config(args))
    try:
        replies = list(session.get("robot/bot/status", timeout=2.0))
    finally:
        session.close()
    assert len(replies) == 1 and replies[0].ok is not None
    assert str(replies[0].ok.key_expr) == "robot/bot/status"
    status = json.loads(replies[0].ok.payload.to_bytes())
    assert status["link"]["state"] == "up" and "loop" in status


def test_teleop_in_a_terminal_drives_and_stops_on_quit(robot: Robot) -> None:
    """Keys typed into a real pty (as over ssh or in tmux): w w = 0.1 m/s, q quits with zero."""
    import pty

    x0 = robot.odom()["x"]
    primary, secondary = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "--connect", robot.endpoint, "teleop"],
        stdin=secondary, stdout=secondary, stderr=subprocess.PIPE, text=True,
    )
    os.close(secondary)
    try:
        screen = b""

        def read_until(marker: bytes, timeout: float = 10.0) -> bytes:
            nonlocal screen
            import select

            deadline = time.monotonic() + timeout
            while marker not in screen and time.monotonic() < deadline:
                ready, _, _ = select.select([primary], [], [], 0.1)
                if ready:
                    screen += os.read(primary, 4096)
            return screen

        assert b"q quit" in read_until(b"q quit")
        os.write(primary, b"ww")
        assert b"v=+0.10 m/s" in read_until(b"v=+0.10 m/s")
        # It drives: faster than 0.05 m/s and more than 5 cm from where it stood.
        wait_for(lambda: (o := robot.odom())["v"] > 0.05 and o["x"] - x0 > 0.06, timeout=20)
        os.write(primary, b"\x1b[A")  # arrow up: one more step
        assert b"v=+0.15 m/s" in read_until(b"v=+0.15 m/s")
        os.write(primary, b"q")
        assert b"stopped" in read_until(b"stopped")
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(primary)
    odom = wait_for(robot.at_rest, timeout=20)
    assert odom["x"] - x0 > 0.05
