"""The daemon's log: a non-blocking sink, a writer thread, rotation at tick boundaries, flush.

The control loop calls :meth:`McapLogSink.log`, which only stamps a per-topic sequence number
and does ``put_nowait`` on a bounded queue: when the queue is full the record is dropped and
counted (a gap in that topic's ``sequence`` shows where). A writer thread JSON-encodes records
and writes them with ``mcap.writer.Writer`` (zstd chunks). It closes the open chunk every
``flush_seconds`` (``Writer.flush``) and fsyncs, so a crash loses at most about that much;
:func:`robotd.logs.salvage.salvage` turns a leftover ``*.mcap.active`` into a readable file.

Rotation is the owner's decision, taken between two ticks: the writer only says that a new file
is due (:meth:`McapLogSink.rotation_due`: the file spans ``rotate_seconds`` of log time, has
reached ``rotate_bytes``, or logging is to be retried after a write error), and the control
loop calls :meth:`McapLogSink.rotate` with the records the next file must begin with (the
controller's state). So every file starts at a tick, with what is needed to re-run it.

Any error while writing (disk full, directory gone or unwritable) turns logging *off*: the
status says so, ``on_event("log_off", reason)`` tells the daemon, and ``log`` keeps returning
at once (counting drops) so control goes on. ``retry_seconds`` later a rotation is due again;
if the new file opens, logging is back on (``on_event("log_on", ...)``).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from robotd.foxglove import FOXGLOVE_SCHEMAS, level_from_python, log_message
from robotd.logs import ACTIVE_SUFFIX
from robotd.logs.mcapfile import (
    PERMISSIVE_SCHEMA,
    JsonSchema,
    OpenFile,
    log_file_name,
    metadata_strings,
    unique_stem,
)
from robotd.logs.salvage import SalvageReport, salvage

SchemaMap = Mapping[str, tuple[str, JsonSchema]]
FirstRecords = Sequence[tuple[str, Mapping[str, Any], int]]
"""(topic, payload, log_time_ns) records a new file begins with."""

_log = logging.getLogger(__name__)


@runtime_checkable
class LogSink(Protocol):
    """What the daemon logs through; ``log`` and ``rotate`` never block."""

    def log(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Queue one JSON-able record. ``log_time_ns``: Unix ns, never 0."""

    def rotation_due(self) -> bool:
        """A new file should start at the next tick boundary (see :meth:`rotate`)."""

    def rotate(self, first: FirstRecords) -> None:
        """End the current file; the next one begins with the records `first`."""

    def status(self) -> dict[str, Any]:
        """{"state": "ok"|"off"|"disabled", "file", "written", "dropped", "bytes", "error"}."""

    def close(self) -> None:
        """Finish the file(s); idempotent."""


class NullLogSink:
    """Logging disabled: counts what it is given, writes nothing."""

    def __init__(self, reason: str | None = None) -> None:
        self.offered = 0
        self.reason = reason

    def log(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        self.offered += 1

    def rotation_due(self) -> bool:
        return False

    def rotate(self, first: FirstRecords) -> None:
        self.offered += len(first)

    def status(self) -> dict[str, Any]:
        return {
            "state": "disabled", "file": None, "written": 0, "dropped": 0, "bytes": 0,
            "error": self.reason,
        }

    def close(self) -> None:
        pass


def _why(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return f"{type(exc).__name__}: {exc}"


@dataclass
class _Record:
    topic: str
    payload: Mapping[str, Any]
    log_time_ns: int
    sequence: int


@dataclass
class _Rotate:
    first: list[_Record]


_STOP = object()


class McapLogSink:
    """The daemon's MCAP log (see module doc and docs/logs.md)."""

    def __init__(
        self,
        directory: Path | str,
        *,
        schemas: SchemaMap,
        metadata: Mapping[str, Any],
        rotate_seconds: float = 600.0,
        rotate_bytes: int = 256 * 2**20,
        flush_seconds: float = 1.0,
        retry_seconds: float = 30.0,
        queue_size: int = 10_000,
        on_event: Callable[[str, str], None] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
        fsync: bool = True,
    ) -> None:
        if min(rotate_seconds, rotate_bytes, flush_seconds, retry_seconds, queue_size) <= 0:
            raise ValueError("rotate_seconds, rotate_bytes, flush_seconds, retry_seconds and "
                             "queue_size must be > 0")
        self.directory = Path(directory)
        self._schemas: dict[str, tuple[str, JsonSchema]] = {**FOXGLOVE_SCHEMAS, **schemas}
        self._metadata = metadata_strings(metadata)
        self._rotate_ns = int(rotate_seconds * 1e9)
        self._rotate_bytes = rotate_bytes
        self._flush_seconds = flush_seconds
        self._retry_seconds = retry_seconds
        self._queue: queue.Queue[_Record | _Rotate | object] = queue.Queue(maxsize=queue_size)
        self._on_event = on_event
        self._clock_ns = clock_ns
        self._fsync = fsync
        self._sequences: dict[str, Iterator[int]] = {}
        # Rotation hand-over: the writer sets _due (a reason); rotate() counts a request, the
        # writer counts it done. Due only while no request is on its way (so one reason gives
        # one rotation). Single words, written by one thread each: no lock needed.
        self._due: str | None = None
        self._asked = 0
        self._done = 0
        self._accepting = False  # log() queues records (a file is open, or one is coming)
        self._lock = threading.Lock()  # guards the counters below, read by status()
        self._state = "disabled"
        self._error: str | None = None
        self._file_name: str | None = None
        self._written = 0
        self._dropped = 0
        self._invalid = 0
        self._unknown_topics: set[str] = set()
        self._bytes_done = 0  # bytes in finished files
        self._bytes_open = 0
        self._flushes = 0
        self._flushed = 0  # messages on disk as of the last flush (what a crash keeps)
        self._files = 0
        self._thread: threading.Thread | None = None
        self._closed = False

    # ---- the caller's side (log from any thread; rotate from one); never blocks

    def _record(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> _Record:
        counter = self._sequences.get(topic)
        if counter is None:
            counter = self._sequences.setdefault(topic, itertools.count(1))
        if log_time_ns <= 0:  # MCAP times are never 0 here: fall back to now
            log_time_ns = self._clock_ns()
        return _Record(topic, payload, log_time_ns, next(counter))

    def _drop(self, n: int = 1) -> None:
        with self._lock:
            self._dropped += n

    def log(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        record = self._record(topic, payload, log_time_ns)  # a drop leaves a sequence gap
        if not self._accepting:
            self._drop()
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self._drop()

    def rotation_due(self) -> bool:
        return self._due is not None and self._asked == self._done

    def rotate(self, first: FirstRecords) -> None:
        """End the current file (or, logging off, try a new one); the next file begins with
        `first`. If the queue is full the rotation stays due, for the next tick."""
        records = [self._record(topic, payload, t) for topic, payload, t in first]
        if self._thread is None or self._closed:
            self._drop(len(records))
            return
        try:
            self._queue.put_nowait(_Rotate(records))
        except queue.Full:
            self._drop(len(records))
            return
        self._asked += 1
        self._accepting = True  # this tick's records follow the state into the new file

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {
                "state": self._state,
                "file": self._file_name,
                "written": self._written,
                "dropped": self._dropped,
                "bytes": self._bytes_done + self._bytes_open,
                "error": self._error,
                "invalid": self._invalid,
                "unknown_topics": sorted(self._unknown_topics),
                "flushes": self._flushes,
                "flushed": self._flushed,
                "files": self._files,  # a count: status goes on the bus every second
                "queued": self._queue.qsize(),
            }

    def start(self, first: FirstRecords = ()) -> list[SalvageReport]:
        """Salvage leftover ``*.mcap.active`` files, open a file that begins with `first`,
        start the writer. A directory that cannot be used turns logging off (retried)."""
        if self._thread is not None:
            raise RuntimeError("McapLogSink.start() called twice")
        reports: list[SalvageReport] = []
        current: OpenFile | None = None
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            leftovers = sorted(self.directory.glob(f"*{ACTIVE_SUFFIX}"))
        except OSError as exc:
            self._turn_off(f"cannot use log directory {self.directory}: {exc.strerror or exc}")
        else:
            reports = [self._salvage(leftover) for leftover in leftovers]
            try:
                current = self._open_file()
            except OSError as exc:
                self._turn_off(f"cannot create a log file in {self.directory}: "
                               f"{exc.strerror or exc}")
        if current is not None:
            self._state, self._accepting = "ok", True
            for topic, payload, t in first:  # the queue is empty: these go first
                self._queue.put_nowait(self._record(topic, payload, t))
        self._thread = threading.Thread(
            target=self._run, args=(current,), name="mcap-writer", daemon=True
        )
        self._thread.start()
        return reports

    def _salvage(self, leftover: Path) -> SalvageReport:
        report = salvage(leftover)
        if report.output is not None:
            with contextlib.suppress(OSError):
                leftover.unlink()
            self._event(
                "log_salvaged",
                f"recovered {report.messages} messages from {leftover.name} into "
                f"{report.output.name} ({report.bytes_dropped} torn bytes dropped)",
            )
        else:
            self._event("log_salvage_failed", f"{leftover.name}: {report.error}")
        return report

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, finish the file (rename .active -> .mcap). Idempotent."""
        if self._closed:
            return
        self._closed = True
        thread = self._thread
        if thread is None:
            return
        # The writer drains the queue before it sees the stop mark.
        with contextlib.suppress(queue.Full):
            self._queue.put(_STOP, timeout=timeout)
        thread.join(timeout)
        self._accepting = False
        if self._state == "ok":
            self._state = "disabled"

    # ---- the writer thread

    def _run(self, current: OpenFile | None) -> None:
        next_flush = time.monotonic() + self._flush_seconds
        retry_at = time.monotonic() + self._retry_seconds
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if isinstance(item, _Rotate):
                current = self._rotate(current, item)
                retry_at = time.monotonic() + self._retry_seconds
                continue
            now = time.monotonic()
            if current is None:  # logging is off: count what comes, retry in a while
                if isinstance(item, _Record):
                    self._drop()
                if now >= retry_at and self._due is None:
                    self._due = "retry"
                next_flush = now + self._flush_seconds  # nothing to flush: only wake up
                continue
            try:
                if isinstance(item, _Record):
                    self._write(current, item)
                if now >= next_flush:
                    self._flush(current)
                    next_flush = now + self._flush_seconds
            except Exception as exc:  # OSError: disk full, dir gone; anything else: a bug
                current = self._fail(current, f"writing {current.active.name}: {_why(exc)}")
                retry_at = time.monotonic() + self._retry_seconds
        if current is not None:
            try:
                self._finish(current)
            except OSError as exc:
                self._fail(current, f"finishing {current.active.name}: {exc.strerror or exc}")

    def _rotate(self, current: OpenFile | None, rotate: _Rotate) -> OpenFile | None:
        self._due = None  # before _done: rotation_due() must not see the old reason again
        self._done += 1
        was_off = current is None
        try:
            if current is not None:
                self._finish(current)
                current = None
            current = self._open_file()
            for record in rotate.first:
                self._write(current, record)
        except Exception as exc:
            what = current.active.name if current is not None else f"a file in {self.directory}"
            self._drop(len(rotate.first))
            return self._fail(current, f"rotating ({what}): {_why(exc)}")
        self._accepting = True
        if was_off:
            with self._lock:
                self._state, self._error = "ok", None
            self._event("log_on", f"logging again, into {current.active.name}")
        return current

    def _fail(self, current: OpenFile | None, reason: str) -> None:
        """Logging off after an error: leave the broken file as .active (salvaged at the
        next start), drop what comes until a rotation opens a new file."""
        if self._asked == self._done:  # else a rotation is on its way: records follow it
            self._accepting = False
        self._turn_off(reason)
        if current is not None:
            current.close()

    def _open_file(self) -> OpenFile:
        stem = unique_stem(self.directory, log_file_name(self._clock_ns()))
        current = OpenFile(self.directory, stem, self._metadata, index=self._files,
                           opened_ns=self._clock_ns(), fsync=self._fsync)
        with self._lock:
            self._file_name = str(current.active)
            self._files += 1
            self._bytes_open = current.size()
        return current

    def _write(self, current: OpenFile, record: _Record) -> None:
        try:
            data = json.dumps(record.payload, separators=(",", ":"), allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            with self._lock:
                self._invalid += 1
            _log.debug("not logging %s: %s", record.topic, exc)
            return
        schema = self._schemas.get(record.topic)
        if schema is None:
            schema = PERMISSIVE_SCHEMA
            with self._lock:
                self._unknown_topics.add(record.topic)
        current.add(record.topic, schema, data, record.log_time_ns, record.sequence)
        assert current.first_log_time is not None
        # Time follows the records' own clock, so a file holds rotate_seconds of data
        # whatever the writer's pace.
        if self._due is None and record.log_time_ns - current.first_log_time >= self._rotate_ns:
            self._due = "time"
        with self._lock:
            self._written += 1

    def _flush(self, current: OpenFile) -> None:
        size = current.flush()  # everything logged so far is now in whole chunks, on disk
        if self._due is None and size >= self._rotate_bytes:  # size grows chunk by chunk
            self._due = "size"
        with self._lock:
            self._flushes += 1
            self._flushed = self._written
            self._bytes_open = size

    def _finish(self, current: OpenFile) -> None:
        size = current.finish()
        with self._lock:
            self._bytes_done += size
            self._bytes_open = 0
            self._flushed = self._written
            self._file_name = str(current.final)

    def _turn_off(self, reason: str) -> None:
        with self._lock:
            self._state = "off"
            self._error = reason
        _log.error("MCAP logging off: %s", reason)
        self._event("log_off", reason)

    def _event(self, kind: str, text: str) -> None:
        if self._on_event is not None:
            try:
                self._on_event(kind, text)
            except Exception:  # a faulty callback must not stop logging
                _log.exception("on_event callback failed")


class McapLogHandler(logging.Handler):
    """A logging.Handler writing Python log records to "/log" as foxglove.Log."""

    def __init__(self, sink: LogSink, topic: str = "/log", level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self._sink = sink
        self._topic = topic

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stamp_ns = int(record.created * 1e9)
            payload = log_message(
                stamp_ns,
                level_from_python(record.levelno),
                record.getMessage(),
                record.name,
                record.pathname,
                record.lineno or 0,
            )
            self._sink.log(self._topic, payload, stamp_ns)
        except Exception:  # logging must never raise into the caller
            self.handleError(record)
