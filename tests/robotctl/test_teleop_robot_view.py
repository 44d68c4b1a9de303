"""`robotctl teleop` shows what the robot does with its commands, not only what it asks.

It had shown ``v=+0.20 m/s`` the whole time the e-stop was latched (the robot in ``stop`` at
v 0), said nothing and exited 0. Driven through a real pty against a real ``robotd --sim``.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.daemon_harness import running_robotd, wait_for
from tests.robotctl.test_live_e2e import Robot

REDRAW = b"\r\x1b[K"  # teleop starts every redraw of its status line with this


class Terminal:
    """robotctl teleop on a pty: what it drew, and keys typed into it."""

    def __init__(self, endpoint: str) -> None:
        import pty

        self.primary, secondary = pty.openpty()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robotctl", "--connect", endpoint, "teleop"],
            stdin=secondary, stdout=secondary, stderr=subprocess.PIPE, text=True,
        )
        os.close(secondary)
        self.screen = b""

    def _read(self, timeout: float) -> None:
        ready, _, _ = select.select([self.primary], [], [], timeout)
        if ready:
            with contextlib.suppress(OSError):  # EIO: the process closed the pty
                self.screen += os.read(self.primary, 4096)

    def last_line(self) -> bytes:
        """The newest status line drawn whole (the one after it may be cut by the read)."""
        lines = self.screen.split(REDRAW)
        return lines[-2] if len(lines) > 2 else b""

    def until(self, pred: object, what: str, timeout: float = 15.0) -> bytes:
        """Read until ``pred(last_line)`` holds; the line."""
        assert callable(pred)
        deadline = time.monotonic() + timeout
        while not pred(self.last_line()):
            assert time.monotonic() < deadline, \
                f"not within {timeout} s: {what}\n{self.screen[-600:]!r}"
            self._read(0.1)
        return self.last_line()

    def type(self, keys: bytes) -> None:
        os.write(self.primary, keys)

    def finish(self, timeout: float = 10.0) -> tuple[int, str]:
        """Wait for the exit, reading the pty so that the process never blocks on it."""
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            assert time.monotonic() < deadline, "teleop did not exit"
            self._read(0.1)
        assert self.proc.stderr is not None
        return self.proc.returncode, self.proc.stderr.read()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        os.close(self.primary)


@pytest.fixture
def robot(tmp_path: Path) -> Iterator[Robot]:
    with running_robotd(tmp_path) as daemon:
        yield Robot(daemon)


def test_teleop_says_refused_while_the_e_stop_is_latched(robot: Robot) -> None:
    assert robot.ctl("estop", "test bump").returncode == 0
    term = Terminal(robot.endpoint)
    try:
        term.until(lambda line: b"v=+0.00 m/s" in line, "the first status line")
        term.type(b"ww")
        # What it asks for, beside the refusal and what the robot does.
        line = term.until(lambda line: b"REFUSED" in line and b"v=+0.10 m/s" in line,
                          "REFUSED on the status line")
        assert b"REFUSED: e-stop latched by zenoh (test bump)" in line
        assert b"robot stop v=+0.00 w=+0.00" in line
        # Released: the next cmd_vel is accepted, the refusal goes and the robot drives.
        assert robot.ctl("release").returncode == 0
        line = term.until(lambda line: b"REFUSED" not in line and b"robot velocity" in line,
                          "the refusal cleared once a cmd_vel is accepted")
        wait_for(lambda: robot.odom()["v"] > 0.05, timeout=20, what="the robot drives")
        # Latched again and quit while refused: said on stderr, exit 1, and it stops.
        assert robot.ctl("estop", "again").returncode == 0
        term.until(lambda line: b"REFUSED: e-stop latched by zenoh (again)" in line,
                   "REFUSED after the second latch")
        term.type(b"q")
        code, err = term.finish()
        assert code == 1, err
        assert "refused" in err and "e-stop latched by zenoh (again)" in err
        assert b"stopped" in term.screen
    finally:
        term.close()
        robot.ctl("release")


def test_the_status_line_shows_the_limited_speed_and_the_refusal() -> None:
    from robotctl.teleop import RobotView, TeleopState, render_line

    asked = TeleopState(linear=0.8, angular=0.0)
    odom = {"mode": "velocity", "stamp": 10.0, "cmd_v": 0.8, "cmd_w": 0.0,
            "limited_v": 0.5, "limited_w": 0.0, "v": 0.49, "w": 0.0}
    view = RobotView().seen(odom, {(0.8, 0.0)})
    line = render_line(asked, "bot", view)
    assert "v=+0.80 m/s" in line and "robot velocity v=+0.50 w=+0.00" in line
    assert "REFUSED" not in line
    refused = view.refusal({"kind": "rejected", "key": "cmd_vel", "stamp": 11.0,
                            "text": "cmd_vel rejected: e-stop latched by zenoh (x)"})
    assert "REFUSED: e-stop latched by zenoh (x)" in render_line(asked, "bot", refused)
    # An odom from before the refusal (the two come on two subscriptions) does not clear it,
    # nor one of another mode; one after it, obeying a command teleop sent, does.
    assert refused.seen(odom, {(0.8, 0.0)}).refused is not None
    later = {**odom, "stamp": 12.0}
    assert refused.seen({**later, "mode": "stop"}, {(0.8, 0.0)}).refused is not None
    assert refused.seen(later, {(0.3, 0.0)}).refused is not None  # another source's command
    assert refused.seen(later, {(0.8, 0.0)}).refused is None
    assert "robot ?" in render_line(asked, "bot", RobotView())
    assert "no odometry" in render_line(asked, "bot", view.gone(3.0))


def test_what_other_publishers_put_on_the_bus_cannot_break_the_status_line() -> None:
    """A refusal quoting a key of escapes and a newline had cleared teleop's screen; a list
    for cmd_v had ended teleop in a TypeError."""
    from robotctl.teleop import RobotView, TeleopState, render_line

    view = RobotView().refusal({"kind": "rejected", "key": "cmd_vel", "stamp": 1.0,
                                "text": "cmd_vel rejected: \x1b[2Jbad key\nY\x07"})
    view = view.seen({"mode": "velo\x1b[31mcity", "stamp": 2.0, "cmd_v": [0.1],
                      "cmd_w": {"x": 1}}, {(0.1, 0.0)})
    line = render_line(TeleopState(), "bot", view)
    assert line.isprintable(), repr(line)
    assert "REFUSED: ?[2Jbad key?Y?" in line and "robot velo?[31mcity" in line


def test_an_idle_teleop_sends_a_few_zeros_then_nothing(robot: Robot) -> None:
    """Open with no key held, teleop streamed zeros at 10 Hz: any other source's goal ended in
    the tick it began, and every lower source was refused while the terminal stood open."""
    import zenoh

    from robotctl.session import make_config

    args = type("Args", (), {"zenoh_config": None, "connect": [robot.endpoint]})()
    session = zenoh.open(make_config(args))
    seen: list[tuple[float, bytes]] = []
    sub = session.declare_subscriber(
        "robot/bot/cmd_vel", lambda s: seen.append((time.monotonic(), s.payload.to_bytes())))
    term = Terminal(robot.endpoint)
    try:
        term.until(lambda line: b"v=+0.00 m/s" in line, "the first status line")
        term.type(b"w")
        term.until(lambda line: b"v=+0.05 m/s" in line, "driving")
        wait_for(lambda: robot.odom()["v"] > 0.02, timeout=20, what="the robot drives")
        term.type(b" ")  # the space bar: stop
        term.until(lambda line: b"v=+0.00 m/s" in line, "stopped")

        def zeros_since_driving() -> int:
            last = max(i for i, (_, p) in enumerate(seen) if b'"linear": 0.05' in p)
            return sum(b'"linear": 0.0,' in p for _, p in seen[last + 1:])

        wait_for(lambda: zeros_since_driving() >= 3, timeout=10, what="three zeros")
        quiet_from = time.monotonic()
        # The robot goes idle and stays there; a goal from elsewhere now runs.
        assert robot.ctl("goto", "0.5", "0").returncode == 0
        wait_for(lambda: robot.odom()["mode"] == "goal", timeout=10, what="the goal running")
        assert robot.ctl("stop").returncode == 0
        assert [p for t, p in seen if t > quiet_from] == []
        term.type(b"q")
        code, err = term.finish()
        assert code == 0, err
    finally:
        term.close()
        sub.undeclare()
        session.close()


def test_the_space_bar_stops_after_teleop_went_quiet(robot: Robot) -> None:
    """Quiet after its three zeros, teleop's space bar sent nothing: a goal from another
    source drove on though the user pressed stop."""
    import zenoh

    from robotctl.session import make_config

    args = type("Args", (), {"zenoh_config": None, "connect": [robot.endpoint]})()
    session = zenoh.open(make_config(args))
    sent: list[bytes] = []
    sub = session.declare_subscriber("robot/bot/cmd_vel",
                                     lambda s: sent.append(s.payload.to_bytes()))
    term = Terminal(robot.endpoint)
    try:
        term.until(lambda line: b"v=+0.00 m/s" in line, "the first status line")
        wait_for(lambda: len(sent) >= 3, timeout=10, what="its three zeros: quiet now")
        assert robot.ctl("goto", "20", "0").returncode == 0  # a minute of driving
        wait_for(lambda: robot.odom()["mode"] == "goal", timeout=10, what="the goal running")
        term.type(b" ")
        wait_for(lambda: robot.odom()["mode"] != "goal", timeout=5, what="the goal ended")
        term.type(b"q")
        code, err = term.finish()
        assert code == 0, err
    finally:
        term.close()
        robot.ctl("stop")
        sub.undeclare()
        session.close()
