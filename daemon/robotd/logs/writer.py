"""The writer thread of :class:`robotd.logs.sink.McapLogSink`: records to the open file,
flush, rotation, the disk budget and logging off/on after a write error.

:class:`LogWriter` holds only the thread's side; the state it works on (queue, counters, lock,
the open file's settings) is set up by ``McapLogSink.__init__``. See the module doc of
:mod:`robotd.logs.sink` for the whole design.
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from robotd.logs.api import Payload
from robotd.logs.budget import enforce
from robotd.logs.mcapfile import PERMISSIVE_SCHEMA, OpenFile, log_file_name, unique_stem
from robotd.messages import encode_json

_log = logging.getLogger("robotd.logs.sink")  # one logger for the whole sink


def _why(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return f"{type(exc).__name__}: {exc}"


@dataclass
class _Record:
    topic: str
    payload: Payload
    log_time_ns: int
    sequence: int


@dataclass
class _Rotate:
    first: list[_Record]


_STOP = object()

Item = _Record | list[_Record] | _Rotate | object
"""One entry of the hand-over: a record, a tick's records, a rotation, or the stop mark."""


def records_in(item: Item) -> int:
    """How many records an entry holds (what dropping it drops)."""
    if isinstance(item, list):
        return len(item)
    if isinstance(item, _Rotate):
        return len(item.first)
    return 1 if isinstance(item, _Record) else 0


class Handover:
    """The queue from the loop to the writer thread, which it does not wake for each entry.

    The writer takes what is queued at its next flush (``take`` with the time left until it),
    or as soon as ``wake_after`` entries wait: records wait here where they would have waited
    in the open chunk anyway, so a crash loses no more, and at 10 Hz the writer wakes once a
    second instead of ten times (a cold thread's wake-up is most of its cost). ``wake_after``
    bounds the work of one wake-up at high loop rates (a second's records at 200 Hz in one go
    missed ticks); 16 entries are more than a second holds at 10 Hz (ten ticks, the status and
    a few events), so there it stays one wake-up a second. A rotation or the stop mark wakes
    it at once.
    """

    def __init__(self, maxsize: int, wake_after: int = 16) -> None:
        self._items: deque[Item] = deque()
        self._maxsize = maxsize
        self._wake_after = min(wake_after, maxsize)  # a full queue always wakes the writer
        self._ready = threading.Condition(threading.Lock())
        self._urgent = False

    def put(self, item: Item, *, urgent: bool = False) -> bool:
        """Queue `item`; False (not queued) when ``maxsize`` entries wait. An urgent entry
        (a rotation, the stop mark: one at a time) is never refused and wakes the writer."""
        with self._ready:
            if not urgent and len(self._items) >= self._maxsize:
                return False
            self._items.append(item)
            if urgent:
                self._urgent = True
                self._ready.notify()
            elif len(self._items) == self._wake_after:
                self._ready.notify()
        return True

    def take(self, timeout: float) -> list[Item]:
        """Every entry queued, in order, once an urgent one or ``wake_after`` entries are
        there, or `timeout` s passed."""
        with self._ready:
            if not self._urgent and len(self._items) < self._wake_after:
                self._ready.wait(timeout)
            self._urgent = False
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


class LogWriter:
    """The writer thread's methods of :class:`robotd.logs.sink.McapLogSink`."""

    def _run(self, current: OpenFile | None) -> None:
        now = time.monotonic()
        next_flush = now + self._flush_seconds
        retry_at = now + self._retry_seconds
        next_budget = now + self._budget_seconds
        stopping = False
        while not stopping:
            items = self._queue.take(max(0.0, next_flush - time.monotonic()))
            for item in items:
                if item is _STOP:  # close() stops accepting records before it
                    stopping = True
                elif isinstance(item, _Rotate):
                    current = self._rotate(current, item)
                    retry_at = time.monotonic() + self._retry_seconds
                elif current is None:  # logging is off: count what comes
                    self._drop(records_in(item))
                else:
                    current = self._write_entry(current, item)
                    if current is None:
                        retry_at = time.monotonic() + self._retry_seconds
                    # Hand the GIL over between entries: the control loop, if it waits for it,
                    # waits for one entry (~0.2 ms), not for the batch or a 5 ms switch interval.
                    time.sleep(0)
            now = time.monotonic()
            if current is None:  # logging is off: retry in a while
                if now >= retry_at and self._due is None:
                    self._due = "retry"
                next_flush = now + self._flush_seconds  # nothing to flush: only wake up
                continue
            try:
                if now >= next_flush:
                    self._flush(current)
                    next_flush = now + self._flush_seconds
                if now >= next_budget:
                    next_budget = now + self._budget_seconds
                    current = self._keep_budget(current)
                    if current is None:
                        retry_at = now + self._retry_seconds
            except Exception as exc:  # OSError: disk full, dir gone; anything else: a bug
                current = self._fail(current, f"writing {current.active.name}: {_why(exc)}")
                retry_at = time.monotonic() + self._retry_seconds
        if current is not None:
            try:
                self._finish(current)
            except OSError as exc:
                self._fail(current, f"finishing {current.active.name}: {exc.strerror or exc}")

    def _write_entry(self, current: OpenFile, item: Item) -> OpenFile | None:
        """Write a record or a tick's records; an error turns logging off (-> None)."""
        # `_run` passes records only: one, or a tick's as one list, handed over at once
        records = item if isinstance(item, list) else [cast(_Record, item)]
        try:
            self._write_records(current, records)
        except Exception as exc:  # OSError: disk full, dir gone; anything else: a bug
            return self._fail(current, f"writing {current.active.name}: {_why(exc)}")
        return current

    def _write_records(self, current: OpenFile, records: list[_Record]) -> None:
        """Write `records` in order. On an error the one that failed and those after it are
        counted as dropped, then the error goes on up."""
        for k, record in enumerate(records):
            try:
                self._write(current, record)
            except Exception:
                self._drop(len(records) - k)
                raise

    def _rotate(self, current: OpenFile | None, rotate: _Rotate) -> OpenFile | None:
        self._due = None  # before _done: rotation_due() must not see the old reason again
        self._done += 1
        was_off = current is None
        try:
            if current is not None:
                self._finish(current)
                current = None
            current = self._open_file()
        except Exception as exc:
            what = current.active.name if current is not None else f"a file in {self.directory}"
            self._drop(len(rotate.first))
            return self._fail(current, f"rotating ({what}): {_why(exc)}")
        try:
            self._write_records(current, rotate.first)
        except Exception as exc:
            return self._fail(current, f"rotating ({current.active.name}): {_why(exc)}")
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

    def _keep_budget(self, current: OpenFile | None) -> OpenFile | None:
        """Delete the oldest finished logs as the budget says; less than ``min_free_bytes``
        free even so: finish `current`, logging off (-> None). Raises OSError from the
        directory only when no file is open (see :meth:`_open_file`)."""
        budget = self._budget
        if budget is None:
            return current
        try:
            usage = enforce(self.directory, budget, keep_prefixes=tuple(self._salvaging),
                            on_delete=self._deleted_one)
        except OSError as exc:
            if current is None:
                raise
            _log.warning("log budget: cannot check %s: %s", self.directory, _why(exc))
            return current
        with self._lock:
            self._free = usage.free_bytes
        if usage.free_bytes >= budget.min_free_bytes:
            return current
        reason = (f"disk almost full: {usage.free_bytes / 2**20:.1f} MiB free in "
                  f"{self.directory}, below min_free_bytes ({budget.min_free_bytes / 2**20:.1f}"
                  " MiB), and " + (
                      f"deleting the finished logs left ({usage.kept_bytes / 2**20:.1f} MiB) "
                      "would not bring it back: something else fills the disk"
                      if usage.kept_bytes else "no finished log left to delete"))
        if current is None:
            raise OSError(errno.ENOSPC, reason)
        try:
            self._finish(current)
        except Exception as exc:
            reason += f"; finishing {current.active.name}: {_why(exc)}"
            self._fail(current, reason)
            return None
        self._fail(None, reason)
        return None

    def _deleted_one(self, path: Path, size: int) -> None:
        with self._lock:
            self._deleted += 1
            self._deleted_bytes += size
        self._event("log_deleted", f"deleted the oldest log {path.name} ({size} bytes) to stay "
                    "within the disk budget")

    def _open_file(self) -> OpenFile:
        self._keep_budget(None)  # room first; below min_free_bytes: OSError, logging stays off
        stem = unique_stem(self.directory, log_file_name(self._clock_ns()))
        current = OpenFile(self.directory, stem, self._metadata, index=self._files,
                           opened_ns=self._clock_ns(), fsync=self._fsync,
                           profile=self._profile, message_index=self._message_index)
        with self._lock:
            self._file_name = str(current.active)
            self._files += 1
            self._bytes_open = current.size()
        return current

    def _write(self, current: OpenFile, record: _Record) -> None:
        try:
            payload = record.payload
            if callable(payload):  # rendered here, not on the loop (robotd.logs.api.Payload)
                payload = payload()
            if self._profile is not None:
                data = self._profile.encode(record.topic, payload, record.log_time_ns)
            else:
                data = encode_json(payload).encode()
        except Exception as exc:  # a record that cannot be rendered or encoded: not the disk's
            # fault, so it is counted and skipped; logging stays on
            with self._lock:
                self._invalid += 1
            _log.debug("not logging %s: %s", record.topic, exc)
            return
        schema = None  # a profile registers its own schemas (OpenFile.add): none generated
        if self._profile is None:
            schema = self._schema(record.topic)
            if schema is None:
                schema = PERMISSIVE_SCHEMA
                with self._lock:
                    self._unknown_topics.add(record.topic)
        current.add(record.topic, schema, data, record.log_time_ns, record.sequence)
        assert current.first_log_time is not None
        # Time follows the records' own clock, so a file holds rotate_seconds of data
        # whatever the writer's pace; a wall clock stepped back (NTP on a robot without a
        # real-time clock) by as much is a span too, or the file would wait for it to catch up.
        if self._due is None and abs(record.log_time_ns - current.first_log_time) \
                >= self._rotate_ns:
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
