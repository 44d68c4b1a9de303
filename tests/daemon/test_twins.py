"""One master per robot: a second daemon under the same name on the same bus refuses to start."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import pick_free_port


def _robotd(tmp: Path, tag: str, listen: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "robotd", "--sim", "--name", "twin", "--listen", listen,
         "--log-dir", str(tmp / tag), *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _ctl(endpoint: str, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robotctl", "--name", "twin", "--connect",
                           endpoint, *argv], capture_output=True, text=True, timeout=30)


def _wait_up(endpoint: str, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 20
    while _ctl(endpoint, "status").returncode != 0:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert time.monotonic() < deadline, "robotd did not come up"
        time.sleep(0.2)


def _end(*procs: subprocess.Popen[str]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_second_daemon_connected_to_the_first_refuses_to_start(tmp_path: Path) -> None:
    a_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    b_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    first = _robotd(tmp_path, "a", a_ep)
    second = None
    try:
        _wait_up(a_ep, first)
        second = _robotd(tmp_path, "b", b_ep, "--connect", a_ep)
        _, err = second.communicate(timeout=30)
        assert second.returncode == 2
        assert "another robotd named 'twin' is already running" in err
        status = json.loads(_ctl(a_ep, "status", "--json").stdout)["status"]
        assert status["mode"] != "starting" and first.poll() is None
        _end(first)
        assert first.returncode == 0
        log = first.stderr.read() if first.stderr else ""
        assert "event twin: another robotd named 'twin' appeared on the bus" in log
    finally:
        _end(first, *([second] if second else []))


def test_two_daemons_started_together_elect_one(tmp_path: Path) -> None:
    a_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    b_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    a = _robotd(tmp_path, "a", a_ep, "--connect", b_ep)
    b = _robotd(tmp_path, "b", b_ep, "--connect", a_ep)
    try:
        deadline = time.monotonic() + 30
        while a.poll() is None and b.poll() is None:
            assert time.monotonic() < deadline, "both daemons kept running"
            time.sleep(0.1)
        loser, winner, winner_ep = (a, b, b_ep) if a.poll() is not None else (b, a, a_ep)
        assert loser.returncode == 2
        assert "already running" in (loser.stderr.read() if loser.stderr else "")
        _wait_up(winner_ep, winner)
        listed = json.loads(_ctl(winner_ep, "list", "--json").stdout)
        assert [r["name"] for r in listed] == ["twin"]
    finally:
        _end(a, b)
