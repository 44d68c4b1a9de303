"""MCAP logging: a non-blocking sink, a writer thread, rotation, flush, crash salvage.

The control loop calls :meth:`McapLogSink.log`, which only stamps a per-topic sequence number
and does ``put_nowait`` on a bounded queue: when the queue is full the record is dropped and
counted (a gap in that topic's ``sequence`` shows where). A writer thread JSON-encodes records
and writes them with ``mcap.writer.Writer`` (zstd chunks). It closes the open chunk every
``flush_seconds`` (``Writer.flush``) and fsyncs, so a crash loses at most about that much;
:func:`salvage` turns a leftover ``*.mcap.active`` into a readable, indexed file.

Any OSError while writing (disk full, directory gone or unwritable) turns logging *off*: the
status says so, ``on_event("log_off", reason)`` tells the daemon, and ``log`` keeps returning
at once (counting drops) so control goes on.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import platform
import queue
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import mcap
from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from robotd import __version__
from robotd.foxglove import FOXGLOVE_SCHEMAS, level_from_python, log_message

JsonSchema = dict[str, Any]
SchemaMap = Mapping[str, tuple[str, JsonSchema]]

ACTIVE_SUFFIX = ".mcap.active"
METADATA_NAME = "robotd"
PERMISSIVE_SCHEMA: tuple[str, JsonSchema] = (
    "robotd.Unknown",
    {"title": "robotd.Unknown", "description": "topic without a declared schema"},
)
# Chunks are closed by time (flush_seconds), this is only a cap for bursts.
CHUNK_SIZE_CAP = 4 * 2**20
MCAP_MAGIC = b"\x89MCAP0\r\n"

_log = logging.getLogger(__name__)


def _mcap_version() -> str:
    return getattr(mcap, "__version__", None) or _dist_version("mcap")


def _dist_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def log_file_name(stamp_ns: int) -> str:
    """``robotd-<UTC time>`` (no suffix), e.g. robotd-20261213T063000Z."""
    moment = datetime.fromtimestamp(stamp_ns / 1e9, tz=UTC)
    return f"robotd-{moment:%Y%m%dT%H%M%SZ}"


def _unique_stem(directory: Path, stem: str) -> str:
    """`stem`, or `stem-1`, `stem-2`... so that neither .mcap nor .mcap.active exists."""
    for n in itertools.count():
        candidate = stem if n == 0 else f"{stem}-{n}"
        if not (directory / f"{candidate}.mcap").exists() and not (
            directory / f"{candidate}{ACTIVE_SUFFIX}"
        ).exists():
            return candidate
    raise AssertionError("unreachable")


def _metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: non-strings are stored as JSON."""
    return {
        str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
        for k, v in metadata.items()
    }


def close_chunk(writer: Writer) -> None:
    """Write the chunk in progress now, whatever its size (what bounds the crash loss)."""
    public = getattr(writer, "flush", None)
    if public is not None:
        public()  # mcap >= 1.6: Writer.flush() finishes the open chunk
    else:  # older mcap: the same step, under its private name
        writer._Writer__finalize_chunk()  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- salvage


@dataclass(frozen=True)
class SalvageReport:
    """What :func:`salvage` kept of a file that was not finished."""

    source: Path
    output: Path | None  # None when nothing could be written
    messages: int  # messages kept
    chunks: int  # whole chunks kept
    bytes_read: int  # bytes of the source that held whole records
    bytes_dropped: int  # trailing bytes that held no whole record (the torn end)
    error: str | None = None  # why reading stopped early, or why nothing was written
    first_time_ns: int | None = None
    last_time_ns: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": str(self.source),
            "output": None if self.output is None else str(self.output),
            "messages": self.messages,
            "chunks": self.chunks,
            "bytes_read": self.bytes_read,
            "bytes_dropped": self.bytes_dropped,
            "error": self.error,
            "first_time_ns": self.first_time_ns,
            "last_time_ns": self.last_time_ns,
        }


class _CountingReader:
    """A read-only stream wrapper that remembers how many bytes were consumed."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self.position = 0

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        self.position += len(data)
        return data


@dataclass
class _Salvaged:
    records: list[Schema | Channel | Message | Metadata | Attachment] = field(default_factory=list)
    chunks: int = 0
    good_bytes: int = 0
    error: str | None = None
    profile: str = ""
    """The header's profile ("ros2" for the ros2 log profile), kept by the rewrite."""


def _read_whole_records(path: Path) -> _Salvaged:
    """Every record up to the last whole (CRC-checked) chunk or record; never raises on a
    torn or corrupt tail, it stops there and says why."""
    out = _Salvaged()
    size = path.stat().st_size
    with path.open("rb") as raw:
        head = raw.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            out.error = "not an MCAP file (bad magic)" if head else "empty file"
            return out
        raw.seek(0)
        counting = _CountingReader(raw)
        reader = StreamReader(counting, emit_chunks=True, record_size_limit=2**31)  # type: ignore[arg-type]
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    kept = Schema | Channel | Message
                    out.records.extend(r for r in inner if isinstance(r, kept))
                    out.chunks += 1
                elif isinstance(record, Schema | Channel | Message | Metadata | Attachment):
                    out.records.append(record)
                elif isinstance(record, Header):
                    out.profile = record.profile
                out.good_bytes = counting.position
        except Exception as exc:  # a torn tail shows up as any parse error
            if out.good_bytes < size:
                where = f"at byte {out.good_bytes} of {size}"
                out.error = (
                    f"torn record {where}"
                    if isinstance(exc, EndOfFile | struct.error)
                    else f"unreadable record {where}: {type(exc).__name__}: {exc}"
                )
        else:
            out.good_bytes = counting.position
    return out


def _recovered_path(source: Path) -> Path:
    name = source.name
    if name.endswith(ACTIVE_SUFFIX):
        stem = name[: -len(ACTIVE_SUFFIX)]
        plain = source.with_name(f"{stem}.mcap")
        if not plain.exists():
            return plain
    else:
        stem = name[: -len(".mcap")] if name.endswith(".mcap") else name
    for n in itertools.count():
        suffix = ".recovered.mcap" if n == 0 else f".recovered-{n}.mcap"
        candidate = source.with_name(stem + suffix)
        if not candidate.exists():
            return candidate
    raise AssertionError("unreachable")


def salvage(path: Path | str, output: Path | str | None = None) -> SalvageReport:
    """Rewrite the readable part of an unfinished MCAP file into a finished, indexed one.

    Output: ``<name>.mcap`` for ``<name>.mcap.active`` when free, else
    ``<name>.recovered.mcap``. The source is left in place (the sink removes its .active
    itself once the rewrite succeeded). Never raises for bad input: see ``report.error``.
    """
    source = Path(path)
    try:
        size = source.stat().st_size
        found = _read_whole_records(source)
    except OSError as exc:
        return SalvageReport(source, None, 0, 0, 0, 0, f"cannot read: {exc.strerror or exc}")
    if not found.records and found.error in ("empty file", "not an MCAP file (bad magic)"):
        return SalvageReport(source, None, 0, 0, 0, size, found.error)
    target = Path(output) if output is not None else _recovered_path(source)
    messages, first, last = 0, None, None
    try:
        with target.open("wb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile=found.profile, library=f"robotd/{__version__} salvage")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for record in found.records:
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schema_ids.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id],
                        log_time=record.log_time,
                        data=record.data,
                        publish_time=record.publish_time,
                        sequence=record.sequence,
                    )
                    messages += 1
                    first = record.log_time if first is None else min(first, record.log_time)
                    last = record.log_time if last is None else max(last, record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type,
                        record.data,
                    )
            writer.add_metadata("robotd.salvage", {
                "source": source.name,
                "messages": str(messages),
                "bytes_dropped": str(size - found.good_bytes),
                "stopped_because": found.error or "",
            })
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            target.unlink()
        return SalvageReport(
            source, None, 0, found.chunks, found.good_bytes, size - found.good_bytes,
            f"cannot write {target}: {exc.strerror or exc}",
        )
    return SalvageReport(
        source, target, messages, found.chunks, found.good_bytes, size - found.good_bytes,
        found.error, first, last,
    )


# --------------------------------------------------------------------------- the sink


@dataclass
class _Record:
    topic: str
    payload: Mapping[str, Any]
    log_time_ns: int
    sequence: int


_STOP = object()


class _File:
    """One open log file: the writer, its channels, and when/where it started."""

    def __init__(self, directory: Path, stem: str) -> None:
        self.active = directory / f"{stem}{ACTIVE_SUFFIX}"
        self.final = directory / f"{stem}.mcap"
        self.stream = self.active.open("xb")
        self.writer = Writer(
            self.stream, chunk_size=CHUNK_SIZE_CAP, compression=CompressionType.ZSTD
        )
        self.channels: dict[str, int] = {}
        self.first_log_time: int | None = None
        self.messages = 0

    def size(self) -> int:
        return self.stream.tell()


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
        queue_size: int = 10_000,
        on_event: Callable[[str, str], None] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
        fsync: bool = True,
        profile: Any = None,
    ) -> None:
        if rotate_seconds <= 0 or rotate_bytes <= 0 or flush_seconds <= 0 or queue_size <= 0:
            raise ValueError(
                "rotate_seconds, rotate_bytes, flush_seconds and queue_size must be > 0"
            )
        self.directory = Path(directory)
        self._schemas: dict[str, tuple[str, JsonSchema]] = {**FOXGLOVE_SCHEMAS, **schemas}
        self._metadata = _metadata_strings(metadata)
        self._rotate_ns = int(rotate_seconds * 1e9)
        self._rotate_bytes = rotate_bytes
        self._flush_seconds = flush_seconds
        self._queue: queue.Queue[_Record | object] = queue.Queue(maxsize=queue_size)
        self._on_event = on_event
        self._clock_ns = clock_ns
        self._fsync = fsync
        self._profile = profile
        """None: JSON records (the default). Else an encoder with ``mcap_profile``,
        ``channel(topic)`` and ``encode(topic, payload, log_time_ns)``
        (robotd.ros2.log_profile.Ros2LogProfile)."""
        self._sequences: dict[str, Iterator[int]] = {}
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
        self._files: list[Path] = []
        self._thread: threading.Thread | None = None
        self._closed = False

    # ---- the caller's side (any thread; never blocks)

    def log(self, topic: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        counter = self._sequences.get(topic)
        if counter is None:
            counter = self._sequences.setdefault(topic, itertools.count(1))
        sequence = next(counter)
        if self._state != "ok":
            with self._lock:
                self._dropped += 1
            return
        if log_time_ns <= 0:  # MCAP times are never 0 here: fall back to now
            log_time_ns = self._clock_ns()
        try:
            self._queue.put_nowait(_Record(topic, payload, log_time_ns, sequence))
        except queue.Full:
            with self._lock:
                self._dropped += 1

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
                "files": len(self._files),  # a count: status goes on the bus every second
                "queued": self._queue.qsize(),
            }

    def start(self) -> list[SalvageReport]:
        """Salvage leftover ``*.mcap.active`` files, open a new file, start the writer."""
        if self._thread is not None:
            raise RuntimeError("McapLogSink.start() called twice")
        reports: list[SalvageReport] = []
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            leftovers = sorted(self.directory.glob(f"*{ACTIVE_SUFFIX}"))
        except OSError as exc:
            self._turn_off(f"cannot use log directory {self.directory}: {exc.strerror or exc}")
            return reports
        for leftover in leftovers:
            report = salvage(leftover)
            reports.append(report)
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
        try:
            current = self._open_file()
        except OSError as exc:
            self._turn_off(f"cannot create a log file in {self.directory}: {exc.strerror or exc}")
            return reports
        self._state = "ok"
        self._thread = threading.Thread(
            target=self._run, args=(current,), name="mcap-writer", daemon=True
        )
        self._thread.start()
        return reports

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
        if self._state == "ok":
            self._state = "disabled"

    def __enter__(self) -> McapLogSink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- the writer thread

    def _run(self, current: _File | None) -> None:
        next_flush = time.monotonic() + self._flush_seconds
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if current is None:  # logging is off: drain and count
                if isinstance(item, _Record):
                    with self._lock:
                        self._dropped += 1
                continue
            try:
                if isinstance(item, _Record):
                    # Time rotation follows the records' own clock, so a file holds
                    # rotate_seconds of data whatever the writer's pace.
                    if (
                        current.first_log_time is not None
                        and item.log_time_ns - current.first_log_time >= self._rotate_ns
                    ):
                        current = self._rotate(current)
                    self._write(current, item)
                now = time.monotonic()
                if now >= next_flush:
                    self._flush(current)
                    next_flush = now + self._flush_seconds
                    # size grows chunk by chunk; a file is never left without messages
                    if current.messages and current.size() >= self._rotate_bytes:
                        current = self._rotate(current)
            except Exception as exc:  # OSError: disk full, dir gone; anything else: a bug
                why = exc.strerror if isinstance(exc, OSError) and exc.strerror else (
                    f"{type(exc).__name__}: {exc}"
                )
                self._turn_off(f"writing {current.active.name}: {why}")
                with contextlib.suppress(Exception):
                    current.stream.close()
                current = None
        if current is not None:
            try:
                if current.messages == 0 and len(self._files) > 1:
                    self._discard(current)  # an empty successor of a rotation says nothing
                else:
                    self._finish(current)
            except OSError as exc:
                self._turn_off(f"finishing {current.active.name}: {exc.strerror or exc}")
                with contextlib.suppress(Exception):
                    current.stream.close()

    def _rotate(self, current: _File) -> _File:
        self._finish(current)
        return self._open_file()

    def _open_file(self) -> _File:
        stem = _unique_stem(self.directory, log_file_name(self._clock_ns()))
        current = _File(self.directory, stem)
        try:
            current.writer.start(
                profile="" if self._profile is None else self._profile.mcap_profile,
                library=f"robotd/{__version__}",
            )
            meta = {
                **self._metadata,
                "robotd_version": __version__,
                "mcap_version": _mcap_version(),
                "python": platform.python_version(),
                "host": platform.node(),
                "file_index": str(len(self._files)),
                "opened_ns": str(self._clock_ns()),
            }
            current.writer.add_metadata(METADATA_NAME, meta)
            current.stream.flush()
        except OSError:
            with contextlib.suppress(Exception):
                current.stream.close()
            raise
        with self._lock:
            self._file_name = str(current.active)
            self._files.append(current.final)
            self._bytes_open = current.size()
        return current

    def _write(self, current: _File, record: _Record) -> None:
        try:
            if self._profile is not None:
                data = self._profile.encode(record.topic, record.payload, record.log_time_ns)
            else:
                data = json.dumps(record.payload, separators=(",", ":"), allow_nan=False).encode()
        except (TypeError, ValueError, KeyError) as exc:
            with self._lock:
                self._invalid += 1
            _log.debug("not logging %s: %s", record.topic, exc)
            return
        channel = current.channels.get(record.topic)
        if channel is None and self._profile is not None:
            spec = self._profile.channel(record.topic)
            channel = current.writer.register_channel(
                record.topic, spec.message_encoding,
                current.writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data),
                spec.metadata,
            )
            current.channels[record.topic] = channel
        if channel is None:
            name, schema = self._schemas.get(record.topic, PERMISSIVE_SCHEMA)
            if record.topic not in self._schemas:
                with self._lock:
                    self._unknown_topics.add(record.topic)
            schema_id = current.writer.register_schema(
                name, "jsonschema", json.dumps(schema, sort_keys=True).encode()
            )
            channel = current.writer.register_channel(record.topic, "json", schema_id)
            current.channels[record.topic] = channel
        current.writer.add_message(
            channel,
            log_time=record.log_time_ns,
            data=data,
            publish_time=record.log_time_ns,
            sequence=record.sequence,
        )
        current.messages += 1
        if current.first_log_time is None:
            current.first_log_time = record.log_time_ns
        with self._lock:
            self._written += 1

    def _flush(self, current: _File) -> None:
        close_chunk(current.writer)  # everything logged so far is now in whole chunks
        current.stream.flush()
        if self._fsync:
            os.fsync(current.stream.fileno())
        with self._lock:
            self._flushes += 1
            self._flushed = self._written
            self._bytes_open = current.size()

    def _finish(self, current: _File) -> None:
        current.writer.finish()
        current.stream.flush()
        if self._fsync:
            os.fsync(current.stream.fileno())
        size = current.size()
        current.stream.close()
        os.replace(current.active, current.final)
        with self._lock:
            self._bytes_done += size
            self._bytes_open = 0
            self._flushed = self._written
            self._file_name = str(current.final)

    def _discard(self, current: _File) -> None:
        current.stream.close()
        current.active.unlink()
        with self._lock:
            self._files.remove(current.final)
            self._bytes_open = 0
            self._file_name = str(self._files[-1])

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

    def __init__(self, sink: Any, topic: str = "/log", level: int = logging.NOTSET) -> None:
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
