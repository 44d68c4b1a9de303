"""A Zenoh router between robotctl and the daemon goes away and comes back: commands flow again
within 5 s, with no restart of the daemon (its session reconnects by itself)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from tests.conftest import pick_free_port

ROUTER = textwrap.dedent("""
    import json, sys, threading, zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(cfg)
    print("up", flush=True)
    try:
        threading.Event().wait()
    finally:
        session.close()
""")


def _router(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up", (
        proc.stderr.read() if proc.stderr else "")
    return proc


def _ctl(router: str, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robotctl", "--name", "routed", "--connect",
                           router, *argv], capture_output=True, text=True, timeout=30)


def _end(proc: subprocess.Popen[str], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def test_commands_flow_again_within_5_s_of_a_router_restart(tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    router = _router(router_ep)
    daemon = subprocess.Popen(
        [sys.executable, "-m", "robotd", "--sim", "--name", "routed", "--listen",
         f"tcp/127.0.0.1:{pick_free_port()}", "--connect", router_ep, "--log-dir",
         str(tmp_path / "logs")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 20
        while _ctl(router_ep, "status").returncode != 0:
            assert daemon.poll() is None, daemon.stderr.read() if daemon.stderr else ""
            assert time.monotonic() < deadline, "robotd not reachable through the router"
            time.sleep(0.2)
        assert _ctl(router_ep, "cmd-vel", "0.1", "0", "--duration", "0.5").returncode == 0
        _end(router, signal.SIGKILL)
        router = _router(router_ep)
        back = time.monotonic()
        while True:
            drive = _ctl(router_ep, "cmd-vel", "0.1", "0", "--duration", "0.5")
            if drive.returncode == 0:
                break
            assert time.monotonic() - back < 5.0, drive.stderr
        assert time.monotonic() - back < 5.0
        assert daemon.poll() is None  # the same daemon, never restarted
        status = json.loads(_ctl(router_ep, "status", "--json").stdout)["status"]
        assert status["uptime"] > time.monotonic() - back
    finally:
        _end(router)
        _end(daemon)
