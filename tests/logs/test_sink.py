"""McapLogSink: clean files, rotation at the owner's call, overflow, salvage, and logging
turning itself off and on again."""

from __future__ import annotations

import errno
import json
import logging
import shutil
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from robotd import foxglove
from robotd.logs import ACTIVE_SUFFIX
from robotd.logs.api import LogSink, McapLogHandler, NullLogSink
from robotd.logs.mcapfile import log_file_name
from robotd.logs.salvage import salvage
from robotd.logs.sink import McapLogSink

from .synthetic import METADATA, T0_NS, run_messages, topic_schemas


def wait_for(condition: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    """Poll a condition (a bound on waiting, not a timing assertion)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def read_all(path: Path) -> list[tuple[str, int, int, int, dict[str, Any]]]:
    with path.open("rb") as f:
        return [
            (c.topic, m.log_time, m.publish_time, m.sequence, json.loads(m.data))
            for _s, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def make_sink(directory: Path, **kw: Any) -> McapLogSink:
    kw.setdefault("flush_seconds", 0.02)
    kw.setdefault("fsync", False)
    return McapLogSink(directory, schemas=topic_schemas(), metadata=METADATA, **kw)


def test_file_name_is_utc_iso_basic() -> None:
    assert log_file_name(T0_NS) == "robotd-20261213T063000Z"


def test_clean_file_opens_indexed_with_every_topic(tmp_path: Path) -> None:
    logged = list(run_messages(60))
    sink = make_sink(tmp_path)
    assert sink.start() == []
    for topic, payload, t in logged:
        sink.log(topic, payload, t)
    sink.close()
    sink.close()  # idempotent

    files = sorted(tmp_path.iterdir())
    assert [f.suffix for f in files] == [".mcap"], files  # renamed, no .active left
    with files[0].open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {t for t, _, _ in logged}
        assert summary.statistics.message_count == len(logged)
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert schemas["/tf"].name == "foxglove.FrameTransform"
        assert schemas["/log"].name == "foxglove.Log"
        assert schemas["/odom"].name == "robotd.Odom"
        assert {s.encoding for s in schemas.values()} == {"jsonschema"}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        assert all(json.loads(s.data) for s in schemas.values())
        (meta,) = [m for m in reader.iter_metadata() if m.name == "robotd"]
        assert meta.metadata["name"] == "testbot"
        assert json.loads(meta.metadata["config"])["name"] == "testbot"
        assert {"robotd_version", "mcap_version", "python"} <= set(meta.metadata)

    messages = read_all(files[0])
    assert [(t, p) for t, _, _, _, p in messages] == [(t, p) for t, p, _ in logged]
    assert all(lt == pt and lt > 0 for _, lt, pt, _, _ in messages)
    per_topic: dict[str, list[int]] = {}
    for topic, _, _, seq, _ in messages:
        per_topic.setdefault(topic, []).append(seq)
    assert all(seqs == list(range(1, len(seqs) + 1)) for seqs in per_topic.values())
    status = sink.status()
    assert status["written"] == len(logged) and status["dropped"] == 0
    assert status["bytes"] == files[0].stat().st_size
    assert status["file"] == str(files[0])
    assert status["unknown_topics"] == []


def test_zero_log_time_is_replaced_by_the_clock(tmp_path: Path) -> None:
    sink = make_sink(tmp_path, clock_ns=lambda: T0_NS)
    sink.start()
    sink.log("/events", {"stamp": 0.0, "kind": "x", "text": "t"}, 0)
    sink.close()
    ((_, log_time, publish_time, _, _),) = read_all(next(tmp_path.glob("*.mcap")))
    assert log_time == publish_time == T0_NS


def test_not_json_payload_is_counted_not_raised(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()
    sink.log("/events", {"bad": object()}, T0_NS)
    sink.log("/events", {"nan": float("nan")}, T0_NS)
    sink.log("/events", {"ok": 1}, T0_NS)
    sink.close()
    assert sink.status()["invalid"] == 2
    assert [p for *_, p in read_all(next(tmp_path.glob("*.mcap")))] == [{"ok": 1}]


def state(k: int) -> tuple[str, dict[str, Any], int]:
    return ("/control/state", {"tick": k}, T0_NS + k * 100_000_000)


def test_rotation_by_log_time_at_the_owners_call(tmp_path: Path) -> None:
    sink = make_sink(tmp_path, rotate_seconds=1.0, clock_ns=lambda: T0_NS)
    sink.start(first=[state(0)])
    assert isinstance(sink, LogSink)
    for k in range(35):  # 3.5 s of odom at 10 Hz -> 4 files
        if sink.rotation_due():  # the writer said so when it wrote the previous record
            sink.rotate([state(k)])
            assert not sink.rotation_due()  # one reason, one rotation
        sink.log("/odom", {"tick": k}, T0_NS + k * 100_000_000)
        wait_for(lambda k=k: sink.status()["written"] == k + 1 + len(sink_files(tmp_path)),
                 "the writer to write the record")
    sink.close()
    names = sorted(p.name for p in tmp_path.iterdir())
    stem = "robotd-20261213T063000Z"
    assert names == [f"{stem}-1.mcap", f"{stem}-2.mcap", f"{stem}-3.mcap", f"{stem}.mcap"]
    contents = [read_all(tmp_path / n) for n in names[3:] + names[:3]]
    # each file begins with the owner's state record; the record 1 s after it closes it
    assert [[(t, p["tick"]) for t, *_, p in c][:2] for c in contents] == [
        [("/control/state", k), ("/odom", k)] for k in (0, 11, 22, 33)
    ]
    assert [[p["tick"] for t, *_, p in c if t == "/odom"] for c in contents] == [
        list(range(0, 11)), list(range(11, 22)), list(range(22, 33)), list(range(33, 35))
    ]
    seqs = [s for c in contents for t, _, _, s, _ in c if t == "/odom"]
    assert seqs == list(range(1, 36))  # the sequence runs on across files


def sink_files(directory: Path) -> list[Path]:
    return sorted(directory.glob("*.mcap")) + sorted(directory.glob(f"*{ACTIVE_SUFFIX}"))


def test_rotation_by_size(tmp_path: Path) -> None:
    sink = make_sink(tmp_path, rotate_bytes=1)  # every flushed chunk makes a rotation due
    sink.start()
    for batch in range(3):
        for topic, payload, t in run_messages(5):
            sink.log(topic, payload, t + batch)
        wait_for(sink.rotation_due, "a flush to make a rotation due")
        sink.rotate([state(batch)])
    sink.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 4
    assert not list(tmp_path.glob(f"*{ACTIVE_SUFFIX}"))
    per_batch = len(list(run_messages(5)))
    assert sum(len(read_all(f)) for f in files) == sink.status()["written"] == 3 * per_batch + 3
    assert sink.status()["files"] == 4


def test_nothing_rotates_unless_the_owner_rotates(tmp_path: Path) -> None:
    sink = make_sink(tmp_path, rotate_seconds=0.5)
    sink.start()
    for k in range(20):
        sink.log("/odom", {"tick": k}, T0_NS + k * 100_000_000)
    wait_for(sink.rotation_due, "the time limit to make a rotation due")
    sink.close()
    (only,) = tmp_path.iterdir()
    assert len(read_all(only)) == 20


def test_null_sink_never_rotates() -> None:
    sink = NullLogSink("disabled")
    assert isinstance(sink, LogSink)
    assert not sink.rotation_due()
    sink.rotate([state(0)])
    sink.log("/odom", {}, T0_NS)
    assert sink.offered == 2 and sink.status()["state"] == "disabled"


def test_queue_overflow_drops_and_counts_without_blocking(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    release = threading.Event()
    sink = make_sink(tmp_path, queue_size=5)
    real_write = sink._write

    def slow_write(current: Any, record: Any) -> None:
        release.wait(10)
        real_write(current, record)

    monkeypatch.setattr(sink, "_write", slow_write)
    sink.start()
    sink.log("/odom", {"k": 0}, T0_NS)
    wait_for(lambda: sink.status()["queued"] == 0, "the writer to take the first record")
    for k in range(1, 9):  # 5 fit in the queue, 3 are dropped; log() returns every time
        sink.log("/odom", {"k": k}, T0_NS + k)
    assert sink.status()["dropped"] == 3
    release.set()
    sink.close()
    messages = read_all(next(tmp_path.glob("*.mcap")))
    assert [p["k"] for *_, p in messages] == [0, 1, 2, 3, 4, 5]
    assert [s for _, _, _, s, _ in messages] == [1, 2, 3, 4, 5, 6]  # 7..9 never written


class Events:
    def __init__(self) -> None:
        self.got: list[tuple[str, str]] = []

    def __call__(self, kind: str, text: str) -> None:
        self.got.append((kind, text))

    def kinds(self) -> list[str]:
        return [k for k, _ in self.got]


@pytest.mark.parametrize("where", ["file_in_place", "under_a_file", "proc"])
def test_unwritable_directory_turns_logging_off(tmp_path: Path, where: str) -> None:
    if where == "file_in_place":
        directory = tmp_path / "logs"
        directory.write_text("not a directory")
    elif where == "under_a_file":
        (tmp_path / "f").write_text("x")
        directory = tmp_path / "f" / "logs"
    else:
        directory = Path("/proc/self/robotd-logs")  # fails even for root
    events = Events()
    sink = make_sink(directory, on_event=events)
    assert sink.start() == []
    status = sink.status()
    assert status["state"] == "off"
    assert str(directory) in status["error"]
    assert events.kinds() == ["log_off"]
    sink.log("/odom", {"x": 1}, T0_NS)  # still fine for the caller
    assert sink.status()["dropped"] == 1
    sink.close()


def test_write_error_mid_run_turns_logging_off(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events = Events()
    sink = make_sink(tmp_path, on_event=events, fsync=True)
    sink.start()
    sink.log("/odom", {"k": 0}, T0_NS)
    wait_for(lambda: sink.status()["flushed"] == 1, "the first flush")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("robotd.logs.mcapfile.os.fsync", full)
    sink.log("/odom", {"k": 1}, T0_NS + 1)
    # the event comes after the state: wait for it (a loaded machine shows the gap)
    wait_for(lambda: events.kinds() == ["log_off"], "logging to turn off")
    status = sink.status()
    assert status["state"] == "off"
    assert "No space left on device" in status["error"]
    for k in range(2, 12):
        sink.log("/odom", {"k": k}, T0_NS + k)
    assert sink.status()["dropped"] == 10
    sink.close()  # no raise; the partial file stays .active for the next start to salvage
    assert len(list(tmp_path.glob(f"*{ACTIVE_SUFFIX}"))) == 1


def test_full_tmpfs_turns_logging_off(tmp_path: Path) -> None:
    import subprocess

    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        events = Events()
        sink = make_sink(mnt, on_event=events)
        sink.start()
        blob = {"noise": __import__("os").urandom(3000).hex()}  # incompressible
        for k in range(200):  # 1.2 MB into 64 KiB
            sink.log("/events", {**blob, "k": k}, T0_NS + k)
            if k % 10 == 0:
                time.sleep(0.03)  # let flushes happen
        # the event comes after the state: wait for it (a loaded machine shows the gap)
        wait_for(lambda: events.kinds() == ["log_off"], "the disk to fill")
        assert sink.status()["state"] == "off"
        assert "No space left on device" in sink.status()["error"]
        assert events.kinds() == ["log_off"]
        sink.log("/events", {"k": -1}, T0_NS)
        sink.close()
        # What reached the disk can be salvaged by the next start on a bigger disk.
        leftover = next(mnt.glob(f"*{ACTIVE_SUFFIX}"))
        copy = tmp_path / leftover.name
        shutil.copy(leftover, copy)
        report = salvage(copy)
        assert report.output is not None and report.messages > 0
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_handler_writes_python_logging_as_foxglove_log(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()
    logger = logging.getLogger("robotd.test_handler")
    logger.propagate = False
    handler = McapLogHandler(sink)
    logger.addHandler(handler)
    try:
        logger.warning("wheel %s stalled", "left")
        logger.error("fault")
    finally:
        logger.removeHandler(handler)
    sink.close()
    messages = read_all(next(tmp_path.glob("*.mcap")))
    assert [t for t, *_ in messages] == ["/log", "/log"]
    first = messages[0][4]
    assert first["level"] == foxglove.LogLevel.WARNING == 3
    assert first["message"] == "wheel left stalled"
    assert first["name"] == "robotd.test_handler"
    assert first["file"].endswith("test_sink.py") and first["line"] > 0
    assert messages[1][4]["level"] == 4
    ts = first["timestamp"]
    assert messages[0][1] == ts["sec"] * 1_000_000_000 + ts["nsec"]


def test_start_twice_is_an_error(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()
    try:
        with pytest.raises(RuntimeError, match="twice"):
            sink.start()
    finally:
        sink.close()


def test_bad_parameters_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="must be > 0"):
        make_sink(tmp_path, queue_size=0)


def test_unknown_topic_gets_a_permissive_schema_and_is_counted(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()
    sink.log("/new/thing", {"a": 1}, T0_NS)
    sink.close()
    assert sink.status()["unknown_topics"] == ["/new/thing"]
    with next(tmp_path.glob("*.mcap")).open("rb") as f:
        summary = make_reader(f).get_summary()
    (channel,) = summary.channels.values()
    assert summary.schemas[channel.schema_id].name == "robotd.Unknown"


def test_status_counts_topics(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()
    logged = list(run_messages(20))
    for topic, payload, t in logged:
        sink.log(topic, payload, t)
    sink.close()
    counts = Counter(t for t, *_ in read_all(next(tmp_path.glob("*.mcap"))))
    assert counts == Counter(t for t, _, _ in logged)


def test_concurrent_loggers_get_unique_sequences(tmp_path: Path) -> None:
    sink = make_sink(tmp_path)
    sink.start()

    def worker(w: int) -> None:
        for k in range(200):
            sink.log("/log", {"w": w, "k": k}, T0_NS + k)

    threads = [threading.Thread(target=worker, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    sink.close()
    seqs = sorted(s for _, _, _, s, _ in read_all(next(tmp_path.glob("*.mcap"))))
    assert seqs == list(range(1, 801))


def test_faulty_event_callback_does_not_stop_logging(tmp_path: Path) -> None:
    def broken(kind: str, text: str) -> None:
        raise RuntimeError("callback bug")

    (tmp_path / "x.mcap.active").write_bytes(b"junk")  # makes start() report an event
    sink = make_sink(tmp_path, on_event=broken)
    sink.start()
    sink.log("/odom", {"x": 1}, T0_NS)
    sink.close()
    assert sink.status()["written"] == 1


def test_unexpected_writer_error_turns_logging_off(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events = Events()
    sink = make_sink(tmp_path, on_event=events)

    def broken(current: Any, record: Any) -> None:
        raise ValueError("bug in the writer")

    monkeypatch.setattr(sink, "_write", broken)
    sink.start()
    sink.log("/odom", {"x": 1}, T0_NS)
    # the event comes after the state: wait for it (a loaded machine shows the gap)
    wait_for(lambda: events.kinds() == ["log_off"], "logging to turn off")
    assert sink.status()["state"] == "off"
    assert "ValueError: bug in the writer" in sink.status()["error"]
    assert events.kinds() == ["log_off"]
    sink.close()


def test_logging_comes_back_after_a_write_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events = Events()
    sink = make_sink(tmp_path, on_event=events, fsync=True, retry_seconds=0.05)
    sink.start(first=[state(0)])
    sink.log("/odom", {"tick": 0}, T0_NS)
    wait_for(lambda: sink.status()["flushed"] == 2, "the first flush")
    real_fsync = __import__("os").fsync

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("robotd.logs.mcapfile.os.fsync", full)
    sink.log("/odom", {"tick": 1}, T0_NS + 1)
    wait_for(lambda: sink.status()["state"] == "off", "logging to turn off")
    sink.log("/odom", {"tick": 2}, T0_NS + 2)  # dropped: off
    monkeypatch.setattr("robotd.logs.mcapfile.os.fsync", real_fsync)  # space again
    wait_for(sink.rotation_due, "a retry to be due")
    sink.rotate([state(3)])
    sink.log("/odom", {"tick": 3}, T0_NS + 3)  # follows the state into the new file
    # the event comes after the state: wait for it (a loaded machine shows the gap)
    wait_for(lambda: events.kinds() == ["log_off", "log_on"], "logging to come back")
    assert sink.status()["state"] == "ok" and sink.status()["error"] is None
    sink.close()
    (new,) = tmp_path.glob("*.mcap")
    assert [(t, p["tick"]) for t, *_, p in read_all(new)] == [
        ("/control/state", 3), ("/odom", 3)
    ]
    assert len(list(tmp_path.glob(f"*{ACTIVE_SUFFIX}"))) == 1  # the broken one, for salvage


def test_a_failed_retry_stays_off_and_retries_again(tmp_path: Path) -> None:
    directory = tmp_path / "logs"
    directory.write_text("not a directory")
    events = Events()
    sink = make_sink(directory, on_event=events, retry_seconds=0.05)
    sink.start(first=[state(0)])
    for k in (1, 2):
        wait_for(sink.rotation_due, "a retry to be due")
        sink.rotate([state(k)])
        wait_for(lambda k=k: events.kinds() == ["log_off"] * (k + 1), "the retry to fail")
    assert sink.status()["state"] == "off"
    directory.unlink()
    directory.mkdir()  # the directory is usable now
    wait_for(sink.rotation_due, "a retry to be due")
    sink.rotate([state(3)])
    wait_for(lambda: sink.status()["state"] == "ok", "logging to come back")
    sink.close()
    (new,) = directory.glob("*.mcap")
    assert [t for t, *_ in read_all(new)] == ["/control/state"]


@pytest.mark.parametrize("message_index", [False, True])
def test_message_indexes_only_when_asked_and_every_reader_path_finds_every_message(
    tmp_path: Path, message_index: bool
) -> None:
    """Without message indexes the summary still indexes each chunk by time and channel: a
    time-range query and a topic filter find the same messages as a full read."""
    logged = list(run_messages(60))
    sink = make_sink(tmp_path, message_index=message_index)
    sink.start()
    for k, (topic, payload, t) in enumerate(logged):
        sink.log(topic, payload, t)
        if k == len(logged) // 2:  # at least two chunks
            wait_for(lambda half=k: sink.status()["flushes"] >= 1
                     and sink.status()["written"] > half, "a first chunk")
    sink.close()
    (path,) = tmp_path.iterdir()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 2
        has_offsets = any(ci.message_index_offsets for ci in summary.chunk_indexes)
        assert has_offsets is message_index
        assert sum(1 for _ in reader.iter_messages()) == len(logged)
        middle = logged[len(logged) // 2][2]
        later = [t for topic, _, t in logged if topic == "/odom" and t >= middle]
        found = [m.log_time for _s, _c, m in reader.iter_messages(
            topics=["/odom"], starting_at=middle)]
        assert found == later
    assert len(read_all(path)) == len(logged)


def test_log_many_writes_a_ticks_records_in_order_or_drops_them_all(tmp_path: Path) -> None:
    logged = list(run_messages(40))
    sink = make_sink(tmp_path / "a")
    sink.log_many(logged[:3])  # not started: not accepting
    assert sink.status()["dropped"] == 3
    sink.start()
    for k in range(0, len(logged), 4):
        sink.log_many(logged[k:k + 4])
    sink.close()
    (path,) = (tmp_path / "a").iterdir()
    messages = read_all(path)
    assert [(t, p) for t, _, _, _, p in messages] == [(t, p) for t, p, _ in logged]
    assert sink.status()["written"] == len(logged)


def test_a_write_error_inside_a_ticks_records_counts_the_rest_as_dropped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events = Events()
    sink = make_sink(tmp_path, on_event=events)
    real_write = sink._write

    def full_on_the_second(current: Any, record: Any) -> None:
        if record.payload.get("k") == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(current, record)

    monkeypatch.setattr(sink, "_write", full_on_the_second)
    sink.start()
    sink.log_many([(f"/t{k}", {"k": k}, T0_NS + k) for k in range(1, 6)])
    wait_for(lambda: events.kinds() == ["log_off"], "logging to turn off")
    status = sink.status()
    assert (status["written"], status["dropped"]) == (1, 4)  # the failed one and the 3 after it
    assert "No space left on device" in status["error"]
    sink.close()


def test_records_wait_for_the_flush_and_a_rotation_or_close_wakes_the_writer(
    tmp_path: Path,
) -> None:
    # A flush period longer than the test: the writer takes records only when woken.
    sink = make_sink(tmp_path, flush_seconds=3600.0)
    sink.start()
    for k in range(5):
        sink.log_many([("/odom", {"k": k}, T0_NS + k), ("/wheels", {"k": k}, T0_NS + k)])
    time.sleep(0.2)  # a chance for a wrong wake-up to show (not a timing assertion)
    assert sink.status()["queued"] == 5 and sink.status()["written"] == 0
    sink.rotate([("/control/state", {"k": "state"}, T0_NS + 10)])  # urgent: at once
    wait_for(lambda: sink.status()["files"] == 2 and sink.status()["written"] == 11,
             "the rotation, with what was queued before it")
    assert sink.status()["queued"] == 0
    sink.log("/odom", {"k": 9}, T0_NS + 20)
    sink.close()  # writes what is queued, then finishes the file
    first, second = sorted(tmp_path.glob("*.mcap"), key=lambda f: read_all(f)[0][1])
    assert [(t, p["k"]) for t, *_, p in read_all(first)] == [
        (topic, k) for k in range(5) for topic in ("/odom", "/wheels")]
    assert [p["k"] for *_, p in read_all(second)] == ["state", 9]


def test_handover_refuses_only_what_exceeds_its_bound_and_keeps_order() -> None:
    from robotd.logs.writer import Handover

    queue = Handover(2)
    assert queue.put("a") and queue.put("b")
    assert not queue.put("c")  # full: the caller counts a drop
    assert queue.put("stop", urgent=True)  # a rotation or the stop mark is never refused
    assert len(queue) == 3
    assert queue.take(10.0) == ["a", "b", "stop"]  # returns at once: an urgent entry waits
    assert queue.take(0.0) == [] and len(queue) == 0
    queue = Handover(100, wake_after=3)  # bounds the work of one wake-up at high loop rates
    for item in "xyz":
        queue.put(item)
    assert queue.take(10.0) == ["x", "y", "z"]  # at once: three entries wait
    assert Handover(2, wake_after=16)._wake_after == 2  # a small queue still wakes it


def test_handover_wakes_a_waiting_writer_on_the_entry_that_reaches_wake_after() -> None:
    from robotd.logs.writer import Handover

    queue = Handover(100, wake_after=3)
    taken: list[list[object]] = []
    writer = threading.Thread(target=lambda: taken.append(queue.take(3600.0)), daemon=True)
    writer.start()
    queue.put("a")
    queue.put("b")
    wait_for(lambda: queue._ready._waiters, "the writer to wait")  # type: ignore[attr-defined]
    assert taken == []
    queue.put("c")  # the third: wakes it, long before its hour is up
    writer.join(20)
    assert not writer.is_alive() and taken == [["a", "b", "c"]]
