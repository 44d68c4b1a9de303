"""The one way tests run a real daemon: ``robotd`` as a subprocess, waited on, always stopped.

:func:`running_robotd` starts ``python -m robotd`` (``--sim`` unless a serial ``port`` is given)
with Zenoh listening on a free loopback port and its own log directory, and waits with a
deadline for systemd's ``READY=1`` (sent after the first control tick, so the bus is open), then,
unless told not to, for the serial link to be up. Whatever happens, it ends the daemon: SIGTERM,
then SIGKILL if it does not exit.

Readiness comes from the daemon's own ``sd_notify`` datagrams on a private abstract socket
(``NOTIFY_SOCKET``), so waiting needs no Zenoh session in the test process; every datagram is
kept in :attr:`Robotd.notices` for tests of the notify protocol itself.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from tests.conftest import pick_free_port

STARTUP_TIMEOUT = 30.0  # s; generous: the test machine is shared and may be fully loaded
STOP_TIMEOUT = 15.0  # s a SIGTERM'd daemon gets before SIGKILL


def wait_for(pred: Callable[[], Any], timeout: float = 5.0, step: float = 0.02,
             what: str = "") -> Any:
    """Poll ``pred`` until truthy (returns it), or fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout} s: {what or pred}")
        time.sleep(step)


class Notices:
    """A receiving sd_notify socket: every line the daemon sent, in order."""

    def __init__(self) -> None:
        self.name = f"robotd-test-{os.getpid()}-{uuid.uuid4().hex[:12]}"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self.sock.bind(b"\0" + self.name.encode())
        self.lines: list[str] = []

    @property
    def address(self) -> str:
        return "@" + self.name  # the NOTIFY_SOCKET spelling of an abstract socket

    def wait(self, pred: Callable[[str], bool], timeout: float,
             alive: Callable[[], bool]) -> str:
        """The first line (already seen or new) for which ``pred`` holds."""
        deadline = time.monotonic() + timeout
        checked = 0
        while True:
            for line in self.lines[checked:]:
                if pred(line):
                    return line
            checked = len(self.lines)
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no such notice within {timeout} s; got {self.lines}")
            running = alive()
            # Wake up now and then to notice the daemon's death; once dead, only read what it
            # sent before exiting (still queued in the socket).
            self.sock.settimeout(min(left, 0.5) if running else 0.0)
            try:
                self.lines += self.sock.recv(4096).decode(errors="replace").split("\n")
            except (TimeoutError, BlockingIOError):
                if not running:
                    raise AssertionError(f"the daemon exited; its notices: {self.lines}") from None

    def close(self) -> None:
        self.sock.close()


class Robotd:
    """A started ``robotd`` process (see :func:`running_robotd`)."""

    def __init__(self, tmp: Path, *args: str, name: str = "bot", port: str | None = None,
                 listen: str | None = "auto", env: dict[str, str] | None = None) -> None:
        self.name = name
        self.endpoint = f"tcp/127.0.0.1:{pick_free_port()}" if listen == "auto" else listen
        self.log_dir = tmp / "logs"
        self.stderr_path = tmp / f"robotd-{uuid.uuid4().hex[:8]}.stderr"
        self.argv = [sys.executable, "-m", "robotd", "--name", name,
                     *(["--sim"] if port is None else ["--port", port]),
                     *([] if self.endpoint is None else ["--listen", self.endpoint]),
                     "--log-dir", str(self.log_dir), *args]
        self.notices = Notices()
        # Not the supervisor of whoever runs the tests: only ours.
        self.env = {k: v for k, v in os.environ.items()
                    if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
        self.env.update({"PYTHONUNBUFFERED": "1", "NOTIFY_SOCKET": self.notices.address})
        self.env.update(env or {})
        # A file, not a pipe nobody reads (a full pipe would block the daemon).
        self._stderr: IO[bytes] = self.stderr_path.open("wb")
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.DEVNULL, stderr=self._stderr,
                                     env=self.env)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def wait_notice(self, prefix: str, timeout: float = STARTUP_TIMEOUT) -> str:
        try:
            return self.notices.wait(lambda line: line.startswith(prefix), timeout, self.alive)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\nrobotd's stderr:\n{self.stderr()[-3000:]}") from None

    def wait_ready(self, timeout: float = STARTUP_TIMEOUT) -> None:
        self.wait_notice("READY=1", timeout)

    def ctl(self, *argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        """``robotctl --name <name> --connect <endpoint> *argv``."""
        assert self.endpoint is not None, "this daemon listens on no endpoint of ours"
        return subprocess.run(
            [sys.executable, "-m", "robotctl", "--name", self.name, "--connect", self.endpoint,
             *argv],
            capture_output=True, text=True, timeout=timeout, check=False,
        )

    def status(self) -> dict[str, Any]:
        done = self.ctl("status", "--json")
        assert done.returncode == 0, done.stderr
        return dict(json.loads(done.stdout)["status"])

    def wait_link_up(self, timeout: float = STARTUP_TIMEOUT) -> None:
        def up() -> bool:
            assert self.alive(), f"robotd exited:\n{self.stderr()[-3000:]}"
            return self.status()["link"]["state"] == "up"

        wait_for(up, timeout, step=0.2, what=f"robotd's link up\n{self.stderr()[-3000:]}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = STOP_TIMEOUT) -> int:
        """Signal the daemon and return its exit code (SIGKILL after ``timeout`` s)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"robotd ignored signal {sig} for {timeout} s") from None

    def close(self) -> None:
        """End the process whatever its state; release the files and the socket."""
        try:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(STOP_TIMEOUT)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        finally:
            self._stderr.close()
            self.notices.close()


@contextlib.contextmanager
def running_robotd(tmp: Path, *args: str, name: str = "bot", port: str | None = None,
                   listen: str | None = "auto", env: dict[str, str] | None = None,
                   link_up: bool = True) -> Iterator[Robotd]:
    """A ready daemon (``READY=1``; the link up unless ``link_up=False``), closed on exit.

    ``port``: a serial device or pty to use instead of ``--sim``; ``listen``: the Zenoh
    endpoint (``"auto"``: a free loopback port; ``None``: only what ``args`` say).
    """
    daemon = Robotd(tmp, *args, name=name, port=port, listen=listen, env=env)
    try:
        daemon.wait_ready()
        if link_up:
            daemon.wait_link_up()
        yield daemon
    finally:
        daemon.close()
