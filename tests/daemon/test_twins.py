"""One master per robot: a second daemon under the same name on the same bus refuses to start."""

from __future__ import annotations

import json
import time
from pathlib import Path

from tests.conftest import pick_free_port
from tests.daemon_harness import Robotd, running_robotd


def _robotd(tmp: Path, tag: str, *extra: str, listen: str = "auto") -> Robotd:
    (tmp / tag).mkdir()
    return Robotd(tmp / tag, *extra, name="twin", listen=listen)


def test_a_second_daemon_connected_to_the_first_refuses_to_start(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    with running_robotd(tmp_path / "a", name="twin") as first:
        second = _robotd(tmp_path, "b", "--connect", str(first.endpoint))
        try:
            assert second.proc.wait(timeout=30) == 2
            assert "another robotd named 'twin' is already running" in second.stderr()
        finally:
            second.close()
        status = first.status()
        assert status["mode"] != "starting" and first.alive()
        assert first.stop() == 0
        assert "event twin: another robotd named 'twin' appeared on the bus" in first.stderr()


def test_two_daemons_started_together_elect_one(tmp_path: Path) -> None:
    a_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    b_ep = f"tcp/127.0.0.1:{pick_free_port()}"
    # Each connects to the other: started together, neither is running yet when they meet.
    a = _robotd(tmp_path, "a", "--connect", b_ep, listen=a_ep)
    b = _robotd(tmp_path, "b", "--connect", a_ep, listen=b_ep)
    try:
        deadline = time.monotonic() + 30
        while a.alive() and b.alive():
            assert time.monotonic() < deadline, "both daemons kept running"
            time.sleep(0.1)
        loser, winner = (a, b) if not a.alive() else (b, a)
        assert loser.proc.returncode == 2
        assert "already running" in loser.stderr()
        winner.wait_ready()
        winner.wait_link_up()
        listed = json.loads(winner.ctl("list", "--json").stdout)
        assert [r["name"] for r in listed] == ["twin"]
    finally:
        a.close()
        b.close()
