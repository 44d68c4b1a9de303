"""Salvage: turn an unfinished MCAP file (a crash, a pulled plug, a full disk) into a finished,
indexed one holding every record up to the last whole, CRC-checked chunk.

Reading uses ``mcap.stream_reader.StreamReader``, which reads records front to back without
the summary an unfinished file lacks; a torn or corrupt tail ends the reading, it never raises.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from robotd import __version__
from robotd.logs import ACTIVE_SUFFIX, MCAP_MAGIC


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
    """A read-only stream wrapper that remembers how many bytes were consumed, and ends (as a
    torn file does) at ``limit``."""

    def __init__(self, raw: IO[bytes], limit: int) -> None:
        self._raw = raw
        self.position = 0
        self._limit = limit

    def read(self, n: int = -1) -> bytes:
        left = self._limit - self.position
        data = self._raw.read(left if n < 0 else min(n, left))
        self.position += len(data)
        return data


_RECORD_HEADER = struct.Struct("<BQ")
_KNOWN_OPCODES = frozenset(range(0x01, 0x10))
"""Header .. DataEnd. The reader skips records of unknown opcodes, as the format allows; in a
file this sink wrote, one is a corrupted header (a chunk's opcode flipped), and skipping it
would drop that chunk silently and keep what follows: not a prefix of what was logged."""


def _framing_end(raw: IO[bytes], size: int) -> tuple[int, str | None]:
    """Where the well-framed records end (known opcodes, whole lengths), and why if early."""
    pos = len(MCAP_MAGIC)
    while pos + _RECORD_HEADER.size <= size:
        raw.seek(pos)
        opcode, length = _RECORD_HEADER.unpack(raw.read(_RECORD_HEADER.size))
        if opcode not in _KNOWN_OPCODES:
            return pos, f"unknown record opcode 0x{opcode:02x} at byte {pos}"
        end = pos + _RECORD_HEADER.size + length
        if end > size:
            break
        pos = end
        if opcode == 0x02:  # Footer: the closing magic follows
            return min(size, pos + len(MCAP_MAGIC)), None
    return pos, None


@dataclass
class _Salvaged:
    records: list[Schema | Channel | Message | Metadata | Attachment] = field(default_factory=list)
    chunks: int = 0
    good_bytes: int = 0
    error: str | None = None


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
        limit, framing_error = _framing_end(raw, size)
        raw.seek(0)
        counting = _CountingReader(raw, limit)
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
        if framing_error is not None and out.error is None:
            out.error = framing_error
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
            writer.start(library=f"robotd/{__version__} salvage")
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
