"""Reading robotd's MCAP logs: one file, or the files of a run, in log-time order.

Every problem with a file (missing, empty, not MCAP, truncated, corrupt, a record that is not
JSON) is a :class:`LogError` whose text names the file and what is wrong with it. A run
(:func:`open_run`, :func:`iter_run`) tolerates damaged files: it reads the others and lists
what it could not read in ``Run.damaged``.
"""

from __future__ import annotations

import json
import stat
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

from robotd.logs import MAX_CHUNK_BYTES, MCAP_MAGIC, METADATA_NAME
from robotd.logs.chunks import ZSTD_FRAME_HEADER_MAX, chunk_problem


class LogError(Exception):
    """What is wrong with a log file; str() names the file."""


def iso(ns: int) -> str:
    """A log time as ISO 8601 UTC, to the millisecond."""
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def check_file(path: Path, *, finished: bool = True) -> int:
    """Raise LogError unless `path` looks like an MCAP file (finished, if asked). -> size"""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except OSError as exc:  # a symlink loop, a directory without search permission
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise LogError(f"{path}: not a regular file")
    try:
        size = st.st_size
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            tail = b""
            if size >= 2 * len(MCAP_MAGIC):
                f.seek(-len(MCAP_MAGIC), 2)
                tail = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise LogError(f"{path}: empty file (0 bytes)")
    if head != MCAP_MAGIC:
        raise LogError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    if finished and tail != MCAP_MAGIC:
        raise LogError(
            f"{path}: truncated or unfinished MCAP file (no footer at the end); "
            f"`robotctl recover {path}` rewrites what it holds into a readable file"
        )
    return size


@dataclass
class LogFile:
    """A finished MCAP file: header, summary (index, statistics) and metadata records."""

    path: Path
    size: int
    library: str
    summary: Any  # mcap.records.Summary
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def robot(self) -> dict[str, str]:
        """The metadata record robotd writes into every file."""
        return self.metadata.get(METADATA_NAME, {})

    @property
    def robot_name(self) -> str | None:
        return self.robot.get("name") or None

    @property
    def start_ns(self) -> int:
        stats = self.summary.statistics
        return stats.message_start_time if stats and stats.message_count else 0

    @property
    def end_ns(self) -> int:
        stats = self.summary.statistics
        return stats.message_end_time if stats and stats.message_count else 0

    def topic_counts(self) -> dict[str, int]:
        stats = self.summary.statistics
        counts: dict[str, int] = {}
        for cid, channel in self.summary.channels.items():
            n = stats.channel_message_counts.get(cid, 0) if stats else 0
            counts[channel.topic] = counts.get(channel.topic, 0) + n
        return counts


CHUNK_OPCODE = 0x06
_CHUNK_HEAD = struct.Struct("<BQQQQI")
"""A Chunk record's start: opcode, length, start and end time, uncompressed size and CRC."""


def _check_chunk_sizes(path: Path, f: BinaryIO, summary: Any) -> None:
    """Every chunk expands to at most what it declares, and that to at most MAX_CHUNK_BYTES:
    checked on the Chunk record itself, and its frame header, before the reader expands
    anything. The library expands a chunk as its record says, whatever the index says: an
    index of 1000 uncompressed bytes before a record of 256 MiB (or no index at all, read
    then in file order) had made an 8.6 kB file take 550 MB."""
    stats = summary.statistics
    if not summary.chunk_indexes and stats is not None and (stats.chunk_count
                                                            or stats.message_count):
        raise LogError(f"{path}: a summary that counts {stats.chunk_count} chunks indexes "
                       "none (damaged, or not a robotd log)")
    for index in summary.chunk_indexes:
        at = index.chunk_start_offset
        f.seek(at)
        head = f.read(_CHUNK_HEAD.size + 4)
        if len(head) < _CHUNK_HEAD.size + 4:
            raise LogError(f"{path}: the chunk indexed at byte {at} is past the file's end")
        opcode, _, _, _, declared, _ = _CHUNK_HEAD.unpack_from(head)
        name = f.read(int.from_bytes(head[-4:], "little") if opcode == CHUNK_OPCODE else 0)
        compression = name.decode("utf-8", "replace")
        if opcode != CHUNK_OPCODE or (compression, declared) != (index.compression,
                                                                 index.uncompressed_size):
            raise LogError(
                f"{path}: the chunk at byte {at} is not the one its index describes "
                f"({compression or 'none'}, {declared} bytes against "
                f"{index.compression or 'none'}, {index.uncompressed_size}: damaged, or not a "
                "robotd log)")
        if declared > MAX_CHUNK_BYTES:
            raise LogError(
                f"{path}: a chunk at byte {at} declares {declared} bytes uncompressed, over "
                f"the {MAX_CHUNK_BYTES // 2**20} MiB a log's chunk may hold (damaged, or not a "
                "robotd log)")
        f.seek(8, 1)  # the records' length; the compressed records follow
        why = chunk_problem(compression, f.read(min(ZSTD_FRAME_HEADER_MAX,
                                                     index.compressed_size)), declared)
        if why is not None:
            raise LogError(f"{path}: {why} (at byte {at}: damaged, or not a robotd log)")


def open_log(path: Path | str) -> LogFile:
    """Check and open a finished MCAP file: header, summary, metadata."""
    from mcap.reader import make_reader

    path = Path(path)
    size = check_file(path)
    try:
        with path.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                raise LogError(f"{path}: MCAP file without a summary section (no index)")
            _check_chunk_sizes(path, f, summary)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except LogError:
        raise
    except Exception as exc:  # the mcap reader raises many kinds on corrupt data
        raise LogError(f"{path}: corrupt MCAP file: {type(exc).__name__}: {exc}") from None
    return LogFile(path, size, header.library, summary, metadata)


def describe(log: LogFile) -> dict[str, Any]:
    """What `robotctl info` shows: span, counts, topics with rates and schemas, metadata."""
    s = log.summary
    stats = s.statistics
    start, end = log.start_ns, log.end_ns
    span = (end - start) / 1e9
    counts = dict(stats.channel_message_counts) if stats else {}
    topics = []
    for cid, channel in sorted(s.channels.items(), key=lambda kv: kv[1].topic):
        schema = s.schemas.get(channel.schema_id)
        n = counts.get(cid, 0)
        topics.append({
            "topic": channel.topic,
            "count": n,
            "rate_hz": round(n / span, 3) if span > 0 else None,
            "schema": schema.name if schema else None,
            "message_encoding": channel.message_encoding,
        })
    compressions = sorted({c.compression or "none" for c in s.chunk_indexes})
    return {
        "file": str(log.path),
        "bytes": log.size,
        "library": log.library,
        "start": iso(start) if start else None,
        "end": iso(end) if end else None,
        "start_ns": start,
        "end_ns": end,
        "duration_s": span,
        "messages": stats.message_count if stats else 0,
        "chunks": len(s.chunk_indexes),
        "compression": compressions,
        "uncompressed_bytes": sum(c.uncompressed_size for c in s.chunk_indexes),
        "topics": topics,
        "schemas": [
            {"id": sid, "name": sc.name, "encoding": sc.encoding}
            for sid, sc in sorted(s.schemas.items())
        ],
        "metadata": log.metadata,
    }


@dataclass(frozen=True, slots=True)
class Message:
    """One logged message; ``data`` is the JSON text as stored."""

    path: Path
    topic: str
    log_time: int
    sequence: int
    data: bytes

    def where(self) -> str:
        return f"{self.path}: {self.topic} at {iso(self.log_time)} (sequence {self.sequence})"

    def json(self) -> Any:
        try:
            return json.loads(self.data)
        except ValueError as exc:  # also bad UTF-8
            raise LogError(f"{self.where()}: not valid JSON: {exc}") from None
        except RecursionError:
            raise LogError(f"{self.where()}: JSON nested too deeply to read") from None

    def record(self) -> dict[str, Any]:
        """The payload, which must be a JSON object."""
        value = self.json()
        if not isinstance(value, dict):
            raise LogError(f"{self.where()}: not a JSON object but {type(value).__name__}")
        return value


def iter_messages(
    log: LogFile, topics: Iterable[str] | None = None, *, log_time_order: bool = False
) -> Iterator[Message]:
    """Messages in the order the daemon logged them (one queue: program order, which is log
    time order unless its wall clock stepped back), or (``log_time_order``) sorted by log
    time; a corrupt chunk mid-file is a LogError, after the messages of the chunks before it.
    File order reads one chunk at a time, ours: the library's queued every chunk's messages
    before it gave the first (a 14 MB file held 152 MB for 3.7 s; a 256 MiB one would need
    about 2.7 GB). Sorted, chunks that overlap in time (a clock step, a hostile file) are all
    held at once (an 11 MB file had taken 774 MB)."""
    from mcap.reader import make_reader

    wanted = None if topics is None else list(topics)
    try:
        with log.path.open("rb") as f:
            if not log_time_order:
                yield from _in_file_order(log, f, wanted)
                return
            reader = make_reader(f, validate_crcs=True)
            for _schema, channel, message in reader.iter_messages(
                topics=wanted, log_time_order=log_time_order
            ):
                yield Message(
                    log.path, channel.topic, message.log_time, message.sequence, message.data
                )
    except LogError:
        raise
    except Exception as exc:
        raise LogError(f"{log.path}: corrupt MCAP data: {type(exc).__name__}: {exc}") from None


def _in_file_order(log: LogFile, f: BinaryIO, wanted: list[str] | None) -> Iterator[Message]:
    """Each chunk read, checked (CRC) and given out before the next is read. Their records
    were checked against their index when the file was opened (:func:`_check_chunk_sizes`)."""
    from mcap.records import Chunk
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader, breakup_chunk

    channels = log.summary.channels
    topic_of = {cid: c.topic for cid, c in channels.items()
                if wanted is None or c.topic in wanted}
    for index in sorted(log.summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
        f.seek(index.chunk_start_offset)
        chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records), None)
        if not isinstance(chunk, Chunk):
            raise LogError(f"{log.path}: no chunk at byte {index.chunk_start_offset}, where "
                           "its index says (damaged, or not a robotd log)")
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, McapMessage) and record.channel_id in topic_of:
                yield Message(log.path, topic_of[record.channel_id], record.log_time,
                              record.sequence, record.data)


def iter_records(
    log: LogFile, topics: Iterable[str] | None = None
) -> Iterator[tuple[Message, dict[str, Any]]]:
    """(message, its JSON object) in log-time order; a record that is not one is a LogError."""
    for m in iter_messages(log, topics):
        yield m, m.record()


@dataclass
class Run:
    """The files of a run, in time order, and those that could not be read (with why)."""

    files: list[LogFile]
    damaged: list[LogError] = field(default_factory=list)


def open_run(paths: Iterable[Path | str]) -> Run:
    """Open each file; a damaged one goes to ``damaged`` instead of stopping the others."""
    run = Run([])
    for path in paths:
        try:
            run.files.append(open_log(path))
        except LogError as exc:
            run.damaged.append(exc)
    run.files.sort(key=lambda log: (log.start_ns, log.path.name))
    return run


def iter_run(run: Run, topics: Iterable[str] | None = None) -> Iterator[Message]:
    """The messages of every file of `run`, file after file (each in log-time order). A file
    that turns out corrupt mid-way ends there: its error is added to ``run.damaged``."""
    wanted = None if topics is None else list(topics)
    for log in run.files:
        try:
            yield from iter_messages(log, wanted)
        except LogError as exc:
            run.damaged.append(exc)
