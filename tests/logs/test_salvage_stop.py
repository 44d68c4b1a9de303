"""A salvage the daemon's stop interrupts, or a kill cut short: nothing is left under a
finished log's name, the leftover stays for the next start, which salvages it whole."""

from __future__ import annotations

import fcntl
import shutil
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import Writer

import robotd.logs.salvage as salvage_module
from robotd.logs import ACTIVE_SUFFIX, SALVAGE_SUFFIX
from robotd.logs.budget import Budget, enforce, finished_logs

from .synthetic import run_messages
from .test_sink import Events, make_sink, read_all, wait_for

PAUSE_AT = 50
"""The salvage pauses after this many messages (of 400): part-way, with its output begun."""


def leftover(tmp_path: Path, n: int = 400) -> tuple[Path, str, list[Any]]:
    """A killed run's ``.active`` (several flushed chunks) alone in a fresh directory: the
    directory, the file's stem, what was logged."""
    logged = list(run_messages(n))
    sink = make_sink(tmp_path / "run")
    sink.start()
    for topic, payload, t in logged:
        sink.log(topic, payload, t)
    wait_for(lambda: sink.status()["flushed"] == len(logged), "everything flushed")
    live = next((tmp_path / "run").glob(f"*{ACTIVE_SUFFIX}"))
    directory = tmp_path / "restart"
    directory.mkdir()
    shutil.copy(live, directory / live.name)  # as the kill left it: no footer
    sink.close()
    return directory, live.name[: -len(ACTIVE_SUFFIX)], logged


class Gate:
    """Holds the salvage's writer after PAUSE_AT messages until `go` (a bound, not a pause
    the test times: the test sets `go` once close() has asked the salvage to stop)."""

    def __init__(self) -> None:
        self.midway = threading.Event()
        self.go = threading.Event()
        self.messages = 0


def pause_the_salvage(monkeypatch: pytest.MonkeyPatch) -> tuple[Gate, list[Any]]:
    """Make the next salvage stop at PAUSE_AT messages until the gate opens; collect the stop
    flag the sink hands it."""
    gate = Gate()

    class PausingWriter(Writer):
        def add_message(self, *args: Any, **kw: Any) -> None:
            super().add_message(*args, **kw)
            gate.messages += 1
            if gate.messages == PAUSE_AT:
                gate.midway.set()
                gate.go.wait(10.0)

    stops: list[Any] = []
    real = salvage_module.salvage

    def salvage(path: Any, output: Any = None, **kw: Any) -> Any:
        stops.append(kw.get("stop"))
        return real(path, output, **kw)

    monkeypatch.setattr(salvage_module, "Writer", PausingWriter)
    monkeypatch.setattr(salvage_module, "salvage", salvage)  # the sink imports it per call
    return gate, stops


def test_a_sink_closed_mid_salvage_leaves_no_finished_file_and_the_next_salvages_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM right after READY had left a truncated ``<stem>.mcap`` (no footer, a finished
    log's name, counted by the budget forever) beside the ``.active``, salvaged again into
    ``.recovered.mcap`` at the next start."""
    directory, stem, logged = leftover(tmp_path)
    source = directory / f"{stem}{ACTIVE_SUFFIX}"
    original = source.read_bytes()
    gate, stops = pause_the_salvage(monkeypatch)
    events = Events()
    sink = make_sink(directory, on_event=events)
    sink.start(salvage_in_background=True)
    assert gate.midway.wait(10.0), "the salvage never got part-way"
    mine = sorted(p.name for p in directory.glob(f"{stem}.*"))
    assert mine == [f"{stem}{ACTIVE_SUFFIX}", f"{stem}.mcap{SALVAGE_SUFFIX}"]  # not .mcap yet
    assert stem not in {p.name.split(".")[0] for p in finished_logs(directory)}

    closer = threading.Thread(target=sink.close, name="closer")
    closer.start()
    wait_for(lambda: bool(stops) and stops[0] is not None and stops[0].is_set(),
             "close() asking the salvage to stop")
    gate.go.set()
    closer.join(10.0)
    assert not closer.is_alive(), "close() did not return"
    assert sorted(p.name for p in directory.glob(f"{stem}.*")) == [f"{stem}{ACTIVE_SUFFIX}"]
    assert source.read_bytes() == original  # kept as it was, for the next start
    assert "log_salvaged" not in events.kinds()
    (stopped,) = [text for kind, text in events.got if kind == "log_salvage_failed"]
    assert source.name in stopped and "stopped" in stopped and "next start" in stopped

    monkeypatch.undo()
    events = Events()
    again = make_sink(directory, on_event=events)
    again.start(salvage_in_background=True)
    wait_for(lambda: again.status()["salvaging"] == 0, "the salvage")
    again.close()
    assert sorted(p.name for p in directory.glob(f"{stem}.*")) == [f"{stem}.mcap"]
    assert len(read_all(directory / f"{stem}.mcap")) == len(logged)  # complete, not a prefix
    assert events.kinds() == ["log_salvaged"]


def test_a_stale_temporary_is_removed_at_start_and_never_counted_as_a_log(
    tmp_path: Path,
) -> None:
    """A salvage killed part-way (a kill -9, a power cut) leaves its temporary: the next start
    removes it and salvages the ``.active`` from scratch under the plain name."""
    directory, stem, logged = leftover(tmp_path)
    source = directory / f"{stem}{ACTIVE_SUFFIX}"
    stale = directory / f"{stem}.mcap{SALVAGE_SUFFIX}"
    stale.write_bytes(source.read_bytes()[: source.stat().st_size // 2])  # begun, no footer
    orphan = directory / f"robotd-20200101T000000Z.mcap{SALVAGE_SUFFIX}"  # its source gone
    orphan.write_bytes(b"x" * 100_000)
    assert finished_logs(directory) == []  # neither is a log: not listed ...
    usage = enforce(directory, Budget(10**12, 0))
    assert usage.total_bytes == source.stat().st_size  # ... nor counted

    events = Events()
    sink = make_sink(directory, on_event=events)
    sink.start(salvage_in_background=True)
    wait_for(lambda: sink.status()["salvaging"] == 0, "the salvage")
    sink.close()
    assert not stale.exists() and not orphan.exists()
    assert sorted(p.name for p in directory.glob(f"{stem}.*")) == [f"{stem}.mcap"]
    assert len(read_all(directory / f"{stem}.mcap")) == len(logged)
    assert events.kinds() == ["log_salvaged"]


def test_a_temporary_a_live_salvage_holds_is_kept(tmp_path: Path) -> None:
    """Another robotd salvaging into the same directory holds its temporary's lock: that one
    is not stale, and this salvage writes under the next free name."""
    directory, stem, logged = leftover(tmp_path)
    live = directory / f"{stem}.mcap{SALVAGE_SUFFIX}"
    with live.open("wb") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        sink = make_sink(directory)
        (report,) = sink.start()
        sink.close()
        assert live.exists()
    assert report.output == directory / f"{stem}.recovered.mcap"
    assert len(read_all(report.output)) == len(logged)


def test_a_stopped_salvage_writes_nothing_and_says_so(tmp_path: Path) -> None:
    directory, stem, _logged = leftover(tmp_path)
    stop = threading.Event()
    stop.set()
    report = salvage_module.salvage(directory / f"{stem}{ACTIVE_SUFFIX}", stop=stop)
    assert report.output is None and report.stopped and report.error is not None
    assert sorted(p.name for p in directory.iterdir()) == [f"{stem}{ACTIVE_SUFFIX}"]


def test_recover_never_replaces_a_file_made_at_its_output_while_it_ran(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`-o` was checked free at the start only, and the final rename replaced a file made there
    meanwhile; a Ctrl-C during it left the temporary behind."""
    directory, stem, _logged = leftover(tmp_path)
    source, out = directory / f"{stem}{ACTIVE_SUFFIX}", directory / "out.mcap"
    real = salvage_module._rewrite

    def rewrite_then_someone_writes(*args: Any, **kw: Any) -> Any:
        result = real(*args, **kw)
        out.write_bytes(b"someone else's")
        return result

    monkeypatch.setattr(salvage_module, "_rewrite", rewrite_then_someone_writes)
    report = salvage_module.salvage(source, out)
    assert report.output is None and "File exists" in str(report.error), report
    assert out.read_bytes() == b"someone else's"
    assert not (directory / f"out.mcap{SALVAGE_SUFFIX}").exists()

    def interrupted(*args: Any, **kw: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(salvage_module, "_rewrite", interrupted)
    with pytest.raises(KeyboardInterrupt):
        salvage_module.salvage(source, directory / "again.mcap")
    assert sorted(p.name for p in directory.iterdir()) == sorted([f"{stem}{ACTIVE_SUFFIX}",
                                                                  "out.mcap"])
