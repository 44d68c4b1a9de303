"""The daemon's log: a non-blocking sink, a writer thread, rotation at tick boundaries, flush.

The control loop calls :meth:`McapLogSink.log`, which only stamps a per-topic sequence number
and appends to a bounded queue (:class:`robotd.logs.writer.Handover`): when the queue is full
the record is dropped and counted (a gap in that topic's ``sequence`` shows where). A writer
thread wakes every ``flush_seconds`` (or once 16 entries wait), renders and JSON-encodes what
is queued, writes it with
``mcap.writer.Writer`` (zstd chunks), closes the open chunk (``Writer.flush``) and fsyncs, so a
crash loses at most about that much;
:func:`robotd.logs.salvage.salvage` turns a leftover ``*.mcap.active`` into a readable file
(under a temporary name until whole: :meth:`McapLogSink.close` stops a salvage still running,
which leaves the leftover for the next start, and that start clears what a killed one left).

Rotation is the owner's decision, taken between two ticks: the writer only says that a new file
is due (:meth:`McapLogSink.rotation_due`: the file spans ``rotate_seconds`` of log time, has
reached ``rotate_bytes``, or logging is to be retried after a write error), and the control
loop calls :meth:`McapLogSink.rotate` with the records the next file must begin with (the
controller's state). So every file starts at a tick, with what is needed to re-run it.

Any error while writing (disk full, directory gone or unwritable) turns logging *off*: the
status says so, ``on_event("log_off", reason)`` tells the daemon, and ``log`` keeps returning
at once (counting drops) so control goes on. ``retry_seconds`` later a rotation is due again;
if the new file opens, logging is back on (``on_event("log_on", ...)``).

With a :class:`robotd.logs.budget.Budget` the writer keeps the directory within it (every
``budget_seconds`` and before each new file): the oldest finished logs are deleted
(``on_event("log_deleted", ...)``); when even that leaves less than ``min_free_bytes`` free, the
file is finished and logging is off until a retry finds the space back.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robotd.foxglove import FOXGLOVE_SCHEMAS
from robotd.logs import ACTIVE_SUFFIX, DAMAGED_SUFFIX, SALVAGE_SUFFIX
from robotd.logs.api import FirstRecords, Payload
from robotd.logs.budget import Budget
from robotd.logs.mcapfile import JsonSchema, OpenFile, metadata_strings
from robotd.logs.staging import remove_stale
from robotd.logs.writer import _STOP, Handover, LogWriter, _Record, _Rotate, records_in

SchemaMap = Mapping[str, tuple[str, JsonSchema]]

if TYPE_CHECKING:
    from robotd.logs.salvage import SalvageReport

_log = logging.getLogger("robotd.logs.sink")

SALVAGE_JOIN_SECONDS = 5.0
"""How long close() waits for a salvage it asked to stop, at most (it stops at its next record:
well under this unless the disk hangs; a daemon thread, it then dies with the process, and its
temporary is cleared at the next start)."""


class McapLogSink(LogWriter):
    """The daemon's MCAP log (see module doc and docs/logs.md)."""

    def __init__(
        self,
        directory: Path | str,
        *,
        schemas: SchemaMap | Callable[[], SchemaMap],
        metadata: Mapping[str, Any],
        rotate_seconds: float = 600.0,
        rotate_bytes: int = 256 * 2**20,
        flush_seconds: float = 1.0,
        retry_seconds: float = 30.0,
        queue_size: int = 10_000,
        on_event: Callable[[str, str], None] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
        fsync: bool = True,
        budget: Budget | None = None,
        budget_seconds: float = 10.0,
        profile: Any = None,
        message_index: bool = False,
    ) -> None:
        if min(rotate_seconds, rotate_bytes, flush_seconds, retry_seconds, queue_size) <= 0:
            raise ValueError("rotate_seconds, rotate_bytes, flush_seconds, retry_seconds and "
                             "queue_size must be > 0")
        self.directory = Path(directory)
        # A function of the schemas is called by the writer thread when it first needs one
        # (the daemon's are generated from its models: time it need not spend before READY).
        self._schema_source = schemas
        self._schemas: dict[str, tuple[str, JsonSchema]] | None = (
            None if callable(schemas) else {**FOXGLOVE_SCHEMAS, **schemas})
        self._metadata = metadata_strings(metadata)
        self._rotate_ns = int(rotate_seconds * 1e9)
        self._rotate_bytes = rotate_bytes
        self._flush_seconds = flush_seconds
        self._retry_seconds = retry_seconds
        self._queue = Handover(queue_size)
        self._on_event = on_event
        self._clock_ns = clock_ns
        self._fsync = fsync
        self._profile = profile
        self._message_index = message_index
        """None: JSON records (the default). Else an encoder with ``mcap_profile``,
        ``channel(topic)`` and ``encode(topic, payload, log_time_ns)``
        (robotd.ros2.log_profile.Ros2LogProfile)."""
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
        self._budget = budget
        self._budget_seconds = budget_seconds
        self._salvaging: set[str] = set()  # stems of leftovers a salvage still works on
        self._salvager: threading.Thread | None = None
        # Set by close(): a background salvage ends at its next record, writing nothing (the
        # thread is a daemon one, so the process had exited under it, leaving half a file).
        self._salvage_stop = threading.Event()
        self._deleted = 0
        self._deleted_bytes = 0
        self._free: int | None = None

    # ---- the caller's side (log from any thread; rotate from one); never blocks

    def _record(self, topic: str, payload: Payload, log_time_ns: int) -> _Record:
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
        if not self._queue.put(record):
            self._drop()

    def log_many(self, records: Sequence[tuple[str, Payload, int]]) -> None:
        """Queue several records as one entry (one lock, one slot of the queue)."""
        batch = [self._record(topic, payload, t) for topic, payload, t in records]
        if not self._accepting:
            self._drop(len(batch))
            return
        if not self._queue.put(batch):
            self._drop(len(batch))

    def _schema(self, topic: str) -> tuple[str, JsonSchema] | None:
        schemas = self._schemas
        if schemas is None:
            source = self._schema_source
            assert callable(source)
            schemas = self._schemas = {**FOXGLOVE_SCHEMAS, **source()}
        return schemas.get(topic)

    def rotation_due(self) -> bool:
        return self._due is not None and self._asked == self._done

    def rotate(self, first: FirstRecords) -> None:
        """End the current file (or, logging off, try a new one); the next file begins with
        `first`. The writer does it at once, before anything logged after this call."""
        records = [self._record(topic, payload, t) for topic, payload, t in first]
        if self._thread is None or self._closed:
            self._drop(len(records))
            return
        self._queue.put(_Rotate(records), urgent=True)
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
                "queued": len(self._queue),
                "deleted": self._deleted,
                "deleted_bytes": self._deleted_bytes,
                "free_bytes": self._free,
                "salvaging": len(self._salvaging),
            }

    def start(self, first: FirstRecords = (), *, salvage_in_background: bool = False
              ) -> list[SalvageReport]:
        """Salvage leftover ``*.mcap.active`` files, open a file that begins with `first`,
        start the writer. A directory that cannot be used turns logging off (retried).
        `salvage_in_background`: the salvage runs in its own thread after the new file is open
        (a killed 256 MiB file takes tens of seconds), and no reports are returned."""
        if self._thread is not None:
            raise RuntimeError("McapLogSink.start() called twice")
        reports: list[SalvageReport] = []
        current: OpenFile | None = None
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._clear_stale_salvages()
            leftovers = sorted(self.directory.glob(f"*{ACTIVE_SUFFIX}"))
        except OSError as exc:
            self._turn_off(f"cannot use log directory {self.directory}: {exc.strerror or exc}")
        else:
            if salvage_in_background:
                self._salvaging = {p.name[: -len(ACTIVE_SUFFIX)] for p in leftovers}
                self._salvager = threading.Thread(target=self._salvage_all, args=(leftovers,),
                                                  name="mcap-salvage", daemon=True)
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
                self._queue.put(self._record(topic, payload, t))
        self._thread = threading.Thread(
            target=self._run, args=(current,), name="mcap-writer", daemon=True
        )
        self._thread.start()
        if self._salvager is not None:
            self._salvager.start()
        return reports

    def _clear_stale_salvages(self) -> None:
        """Remove what a salvage killed part-way left (its temporary; the leftover itself is
        still there, and is salvaged again from its start). A live one, another robotd's
        sharing the directory, holds its lock and is kept."""
        for temporary in self.directory.glob(f"*.mcap{SALVAGE_SUFFIX}"):
            if remove_stale(temporary):
                _log.info("removed %s, left by a salvage that did not finish", temporary.name)

    def _salvage_all(self, leftovers: list[Path]) -> None:
        try:
            for leftover in leftovers:
                if self._salvage_stop.is_set():
                    break  # the rest stay .active, for the next start
                self._salvage(leftover)
                self._salvaging.discard(leftover.name[: -len(ACTIVE_SUFFIX)])
        finally:
            self._salvaging.clear()

    def _salvage(self, leftover: Path) -> SalvageReport:
        from robotd.logs.salvage import salvage  # its reader (and lz4) only when needed

        report = salvage(leftover, stop=self._salvage_stop)
        if report.stopped:
            self._event("log_salvage_failed",
                        f"{leftover.name}: salvage stopped (the logger is closing), nothing "
                        "written; the file is kept and salvaged at the next start")
            return report
        if report.output is None and not leftover.exists():
            return report  # finished by its writer meanwhile (another robotd's)
        if report.output is None:
            self._event("log_salvage_failed", f"{leftover.name}: {report.error}")
        elif report.damaged:
            # Damage before the torn end: what follows it may still be read by other means,
            # so the bytes are kept, out of the way of the next start's salvage.
            kept = leftover.with_name(leftover.name[: -len(ACTIVE_SUFFIX)] + DAMAGED_SUFFIX)
            with contextlib.suppress(OSError):
                leftover.rename(kept)
            self._event(
                "log_salvaged",
                f"recovered {report.messages} messages from {leftover.name} into "
                f"{report.output.name}, up to damage ({report.error}); the file is kept as "
                f"{kept.name}",
            )
        else:
            with contextlib.suppress(OSError):
                leftover.unlink()
            self._event(
                "log_salvaged",
                f"recovered {report.messages} messages from {leftover.name} into "
                f"{report.output.name} ({report.bytes_dropped} torn bytes dropped)",
            )
        return report

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, finish the file (rename .active -> .mcap), stop a salvage
        still running (its leftover stays for the next start). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._salvage_stop.set()  # first: it winds down while the writer finishes
        thread = self._thread
        if thread is None:
            return
        # The writer writes what is queued before it sees the stop mark; whatever is logged
        # from another thread from now on is counted as dropped.
        self._accepting = False
        self._queue.put(_STOP, urgent=True)
        thread.join(timeout)
        left = self._queue.take(0.0)  # raced past the check in log(): counted, not lost
        self._drop(sum(map(records_in, left)))
        if self._state == "ok":
            self._state = "disabled"
        salvager = self._salvager
        if salvager is not None:
            salvager.join(min(timeout, SALVAGE_JOIN_SECONDS))
            if salvager.is_alive():
                _log.warning("the salvage did not stop within %.0f s; its temporary is "
                             "removed at the next start", SALVAGE_JOIN_SECONDS)
