"""The e-stop latch outlives the process: a crash, a watchdog kill or a restart keeps it.

It had lived only in the inbox, and the shipped unit restarts robotd by itself 5 s after a
crash or a watchdog kill (SIGABRT): the new daemon came up released, and a client still
streaming cmd_vel drove the robot at PWM 92 with nobody having released the e-stop.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from robotd.estop_record import RECORD_NAME, SOURCE_UNREADABLE, EstopRecord
from robotd.inbox import EstopState
from tests.daemon.test_tick import _daemon, _events
from tests.daemon_harness import running_robotd

LATCHED = EstopState(True, 1_700_000_000.0, "zenoh", "person in the way", 1)


def test_a_latch_is_restored_and_a_release_is_kept(tmp_path: Path) -> None:
    record = EstopRecord(tmp_path)
    assert record.restore() is None  # never latched here
    assert record.keep(LATCHED)
    assert EstopRecord(tmp_path).restore() == LATCHED
    assert record.keep(EstopState(presses=1))
    assert EstopRecord(tmp_path).restore() is None
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("text", ["{", "[]", '{"latched": "yes"}', '{"latched": true, '
                                  '"presses": -1}', '{"latched": true, "since": "noon"}'])
def test_an_unreadable_record_starts_latched(tmp_path: Path, text: str) -> None:
    (tmp_path / RECORD_NAME).write_text(text)
    state = EstopRecord(tmp_path).restore()
    assert state is not None and state.latched and state.source == SOURCE_UNREADABLE
    assert str(tmp_path / RECORD_NAME) in (state.reason or "")


def test_a_record_that_cannot_be_written_is_said_once(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    d, _, bus = _daemon(log_dir=str(blocker))
    d.commands.estop("zenoh", "bump")
    d.commands.release("zenoh")
    d.commands.estop("zenoh", "bump again")
    faults = [e for e in _events(bus, "fault") if "e-stop latch" in e["text"]]
    assert len(faults) == 1 and str(blocker) in faults[0]["text"]
    assert d.inbox.estop_state.latched  # the latch itself holds in memory


def test_a_flood_of_presses_and_releases_writes_twice_a_tick(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import robotd.estop_record as estop_record

    writes: list[Path] = []
    real = estop_record.os.replace

    def counted(src: Path, dst: Path) -> None:
        writes.append(dst)
        real(src, dst)

    monkeypatch.setattr(estop_record.os, "replace", counted)
    d, _, _ = _daemon(log_dir=str(tmp_path))
    for _ in range(500):
        d.commands.estop("zenoh", "flood")
        d.commands.release("zenoh")
    assert len(writes) == 1  # the first latch, at once
    d.tick(0.1)
    assert len(writes) == 2  # the release, at the tick
    assert EstopRecord(tmp_path).restore() is None


def test_a_daemon_restarted_after_a_crash_is_still_latched(tmp_path: Path) -> None:
    with running_robotd(tmp_path) as first:
        assert first.ctl("estop", "person in the way").returncode == 0
        assert json.loads((first.log_dir / RECORD_NAME).read_text())["latched"] is True
        assert first.stop(signal.SIGABRT) != 0  # what systemd's watchdog sends
    with running_robotd(tmp_path) as second:
        estop = second.status()["estop"]
        assert estop["latched"] and estop["reason"] == "person in the way"
        assert "still latched from the previous run" in second.stderr()
        moved = second.ctl("cmd-vel", "0.2", "0", "--duration", "0.3")
        assert moved.returncode != 0 and "e-stop latched" in moved.stderr
        assert second.ctl("release", "clear").returncode == 0
        assert not second.status()["estop"]["latched"]
    with running_robotd(tmp_path) as third:  # released, and that was kept
        assert not third.status()["estop"]["latched"]
