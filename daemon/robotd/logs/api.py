"""What the daemon logs through (:class:`LogSink`), the sink when logging is off, and the
Python logging handler that writes to a sink. The MCAP sink itself is :mod:`.sink`."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

from robotd.foxglove import level_from_python, log_message

FirstRecords = Sequence[tuple[str, Mapping[str, Any], int]]
"""(topic, payload, log_time_ns) records a new file begins with."""

Payload = Mapping[str, Any] | Callable[[], Mapping[str, Any]]
"""A record's payload, or a function of no arguments the writer thread calls for it: a tick's
derived records are rendered (rounded) there, in a batch, instead of on the control loop. The
function must read only values nobody changes afterwards (the tick's snapshot)."""


@runtime_checkable
class LogSink(Protocol):
    """What the daemon logs through; ``log`` and ``rotate`` never block."""

    def log(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Queue one JSON-able record. ``log_time_ns``: Unix ns, never 0."""

    def log_many(self, records: Sequence[tuple[str, Payload, int]]) -> None:
        """Queue (topic, payload, log_time_ns) records together (a tick's)."""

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

    def log_many(self, records: Sequence[tuple[str, Payload, int]]) -> None:
        self.offered += len(records)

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
