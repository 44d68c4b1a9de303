"""Salvage: turn an unfinished MCAP file (a crash, a pulled plug, a full disk) into a finished,
indexed one holding every record up to the last whole, CRC-checked chunk.

Reading uses ``mcap.stream_reader.StreamReader``, which reads records front to back without
the summary an unfinished file lacks; a torn or corrupt tail ends the reading, it never raises.

The output is written under a temporary name (``<output>.salvage``, locked while written) and
renamed onto its own only once whole and on disk: a salvage killed or stopped part-way never
leaves a footer-less file under a finished log's name (it had: a truncated ``<stem>.mcap``
beside the ``.active``, salvaged again into ``.recovered.mcap``, the broken one kept forever).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import itertools
import os
import stat
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from robotd import __version__
from robotd.logs import ACTIVE_SUFFIX, MAX_CHUNK_BYTES, MCAP_MAGIC
from robotd.logs.chunks import ZSTD_FRAME_HEADER_MAX, chunk_problem
from robotd.logs.staging import fsync_directory, publish, reserve, temporary_path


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
    damaged: bool = False
    """Reading stopped before the torn end, at damage (a bad CRC, a record that overruns its
    length, an unknown record): the bytes after it may hold more, so the source is kept."""
    stopped: bool = False
    """Asked to stop before the end (the daemon stopping): nothing written, the source kept."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": str(self.source),
            "output": None if self.output is None else str(self.output),
            "messages": self.messages,
            "chunks": self.chunks,
            "bytes_read": self.bytes_read,
            "bytes_dropped": self.bytes_dropped,
            "error": self.error,
            "damaged": self.damaged,
            "stopped": self.stopped,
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


IN_USE = "being written by another process (it holds the file's lock)"
FINISHED = "finished by its writer meanwhile"
STOPPED = "stopped before the end, as asked: nothing written"

_CHUNK_HEAD = struct.Struct("<QQQII")
"""A chunk's first fields: start and end time, uncompressed size and CRC, then the length of
its compression's name (the name and the records' length follow)."""


def _chunk_length_problem(raw: IO[bytes], pos: int, length: int) -> str | None:
    """Whether a chunk's record length disagrees with the lengths inside it (what a flipped
    bit in it gives: a torn end's chunk has both, written together), None when it agrees or
    too little of it is left to tell."""
    raw.seek(pos + _RECORD_HEADER.size)
    head = raw.read(_CHUNK_HEAD.size)
    if len(head) < _CHUNK_HEAD.size:
        return None
    name_length = _CHUNK_HEAD.unpack(head)[4]
    if name_length > 64:  # "zstd", "lz4" or "": the field itself is damaged
        return f"a chunk at byte {pos} names a compression of {name_length} bytes"
    raw.seek(name_length, 1)
    records = raw.read(8)
    if len(records) < 8:
        return None
    inner = _CHUNK_HEAD.size + name_length + 8 + int.from_bytes(records, "little")
    if inner != length:
        return f"a chunk at byte {pos} declares {length} bytes, its records {inner}"
    return None


def _framing(raw: IO[bytes], size: int) -> tuple[set[int], int, str | None]:
    """The ends of the well-framed records (known opcodes, whole lengths), where they stop,
    and why if that is before the torn end. A record that runs past the end of the file is
    the torn end, unless its length is one robotd never writes or (a chunk) disagrees with
    the lengths inside it: then it is damage, and what follows it may still be whole."""
    ends: set[int] = set()
    pos = len(MCAP_MAGIC)
    while pos + _RECORD_HEADER.size <= size:
        raw.seek(pos)
        opcode, length = _RECORD_HEADER.unpack(raw.read(_RECORD_HEADER.size))
        if opcode not in _KNOWN_OPCODES:
            return ends, pos, f"unknown record opcode 0x{opcode:02x} at byte {pos}"
        if length > MAX_CHUNK_BYTES:
            return ends, pos, f"a record at byte {pos} declares {length} bytes"
        problem = _chunk_length_problem(raw, pos, length) if opcode == 0x06 else None
        if problem is not None:
            return ends, pos, problem
        end = pos + _RECORD_HEADER.size + length
        if end > size:
            break
        pos = end
        ends.add(pos)
        if opcode == 0x02:  # Footer: the closing magic follows (a cut one is the torn end)
            return ends, pos + len(MCAP_MAGIC) if pos + len(MCAP_MAGIC) <= size else pos, None
    return ends, pos, None


Record = Schema | Channel | Message | Metadata | Attachment


@dataclass
class _Reading:
    """The state of one pass over a source; :meth:`records` yields as it reads."""

    raw: IO[bytes]
    size: int
    chunks: int = 0
    good_bytes: int = 0
    error: str | None = None
    """Why reading stopped before the torn end (damage); None when it reached it."""

    @property
    def damaged(self) -> bool:
        return self.error is not None

    def records(self) -> Iterator[Record | Header]:
        """Every record up to the last whole (CRC-checked) chunk or record, one at a time (a
        killed 256 MiB file is never held in memory); never raises on a torn or damaged
        file: it stops there and says why."""
        self.good_bytes = len(MCAP_MAGIC)  # a torn Header is a torn end too
        try:
            ends, limit, framing_error = _framing(self.raw, self.size)
        except (OSError, struct.error) as exc:  # the disk, or a file shrinking under us
            self.error = f"cannot read: {getattr(exc, 'strerror', None) or exc}"
            return
        self.raw.seek(0)
        counting = _CountingReader(self.raw, limit)
        reader = StreamReader(counting, emit_chunks=True, record_size_limit=2**31)  # type: ignore[arg-type]
        try:
            for record in reader.records:
                if counting.position not in ends:
                    # A length inside the record (a chunk's records length) ran past the end
                    # its own header gave: whatever was read is not what was written.
                    raise _Damage(f"a record ending at byte {counting.position} overruns "
                                  "its declared length")
                if isinstance(record, Chunk):
                    if record.uncompressed_size > MAX_CHUNK_BYTES:
                        raise _Damage(f"a chunk declares {record.uncompressed_size} bytes "
                                      f"uncompressed, over {MAX_CHUNK_BYTES // 2**20} MiB")
                    bomb = chunk_problem(record.compression,
                                         record.data[:ZSTD_FRAME_HEADER_MAX],
                                         record.uncompressed_size)
                    if bomb is not None:
                        raise _Damage(bomb)
                    inner = breakup_chunk(record, validate_crc=True)
                    self.chunks += 1
                    yield from (r for r in inner if isinstance(r, Schema | Channel | Message))
                elif isinstance(record, Record | Header):
                    yield record
                self.good_bytes = counting.position
        except Exception as exc:  # a torn tail shows up as any parse error
            at_tail = self.good_bytes == limit and isinstance(exc, EndOfFile | struct.error)
            if not at_tail:
                where = f"at byte {self.good_bytes} of {self.size}"
                self.error = (
                    f"torn record {where}" if isinstance(exc, EndOfFile | struct.error)
                    else f"damaged record {where}: {exc}" if isinstance(exc, _Damage)
                    else f"unreadable record {where}: {type(exc).__name__}: {exc}"
                )
        else:
            self.good_bytes = counting.position
        if framing_error is not None and self.error is None:
            self.error = framing_error


class _Damage(Exception):
    """What was read is not what was written (found by a check of our own)."""


class _Stopped(Exception):
    """The caller asked the salvage to stop (checked between records)."""


def _recovered_paths(source: Path) -> Iterator[Path]:
    """The output names to try, in order, for the default output."""
    name = source.name
    if name.endswith(ACTIVE_SUFFIX):
        stem = name[: -len(ACTIVE_SUFFIX)]
        yield source.with_name(f"{stem}.mcap")
    else:
        stem = name[: -len(".mcap")] if name.endswith(".mcap") else name
    for n in itertools.count():
        yield source.with_name(stem + (".recovered.mcap" if n == 0 else f".recovered-{n}.mcap"))


def _open_output(source: Path, output: Path | None) -> tuple[Path, IO[bytes]]:
    """The output's name and its temporary, open: `output`, or the first free default name
    (one a live salvage writes is not free). OSError when it cannot be created."""
    if output is not None:
        if os.path.lexists(output):  # never over an existing file (`recover -o`)
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(output))
        return output, reserve(output)
    for candidate in _recovered_paths(source):
        if candidate.exists():
            continue
        try:
            return candidate, reserve(candidate)
        except FileExistsError:
            continue
    raise AssertionError("unreachable")


def salvage(path: Path | str, output: Path | str | None = None, *,
            stop: threading.Event | None = None) -> SalvageReport:
    """Rewrite the readable part of an unfinished MCAP file into a finished, indexed one,
    record by record as they are read.

    Output: ``<name>.mcap`` for ``<name>.mcap.active`` when free, else
    ``<name>.recovered.mcap``; written as ``<output>.salvage`` and renamed once whole. The
    source is left in place (the sink removes its .active itself once the rewrite succeeded,
    and keeps it if ``report.damaged``). `stop` set: the salvage ends at the next record,
    removes what it wrote and reports ``stopped``. Never raises for bad input: see
    ``report.error``.
    """
    source = Path(path)
    try:
        # Not blocking: a FIFO under a leftover's name would hang the open.
        raw = os.fdopen(os.open(source, os.O_RDONLY | os.O_NONBLOCK), "rb")
    except OSError as exc:
        return SalvageReport(source, None, 0, 0, 0, 0, f"cannot read: {exc.strerror or exc}")
    with raw:
        try:
            st = os.fstat(raw.fileno())
            if not stat.S_ISREG(st.st_mode):
                return SalvageReport(source, None, 0, 0, 0, 0, "not a regular file")
            # Its writer holds this lock while it writes (robotd.logs.mcapfile.OpenFile): a
            # live file of another robotd sharing the directory is not a leftover.
            try:
                fcntl.flock(raw.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return SalvageReport(source, None, 0, 0, 0, 0, IN_USE)
            except OSError:  # a file system without locks (ENOLCK): nobody can hold one
                pass
            try:
                now = os.stat(source)
            except FileNotFoundError:
                now = None
            if now is None or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
                # its writer finished it between our open and our lock (renamed it away)
                return SalvageReport(source, None, 0, 0, 0, 0, FINISHED)
            size = st.st_size
            head = raw.read(len(MCAP_MAGIC))
        except OSError as exc:
            return SalvageReport(source, None, 0, 0, 0, 0, f"cannot read: {exc.strerror or exc}")
        if head != MCAP_MAGIC:
            error = "not an MCAP file (bad magic)" if head else "empty file"
            return SalvageReport(source, None, 0, 0, 0, size, error)
        if output is not None:
            with contextlib.suppress(OSError):  # (no output yet: nothing to compare)
                if os.path.samefile(output, source):  # read while written over: both lost
                    return SalvageReport(source, None, 0, 0, 0, size,
                                         f"the output {output} is the file itself: give another")
        reading = _Reading(raw, size)
        try:
            target, stream = _open_output(source, None if output is None else Path(output))
        except OSError as exc:
            return SalvageReport(source, None, 0, 0, 0, size,
                                 f"cannot write {output or exc.filename}: {exc.strerror or exc}")
        temporary = temporary_path(target)
        try:
            with stream:  # closed (its lock released) only once it has its name
                messages, first, last = _rewrite(reading, stream, source.name, stop)
                publish(temporary, target)
            fsync_directory(target.parent)
        except BaseException as exc:  # Ctrl-C in `recover` too: no temporary left behind
            with contextlib.suppress(OSError):
                temporary.unlink()
            if not isinstance(exc, OSError | _Stopped):
                raise
            if isinstance(exc, _Stopped):
                return SalvageReport(source, None, 0, reading.chunks, reading.good_bytes,
                                     size - reading.good_bytes, STOPPED, stopped=True)
            return SalvageReport(
                source, None, 0, reading.chunks, reading.good_bytes, size - reading.good_bytes,
                f"cannot write {target}: {exc.strerror or exc}",
            )
    return SalvageReport(
        source, target, messages, reading.chunks, reading.good_bytes, size - reading.good_bytes,
        reading.error, first, last, reading.damaged,
    )


def _rewrite(reading: _Reading, stream: IO[bytes], source_name: str,
             stop: threading.Event | None = None) -> tuple[int, int | None, int | None]:
    """Write what `reading` yields into a finished file on `stream`: (messages, first and
    last log time). Raises _Stopped once `stop` is set (a record is at most one chunk's
    breakup away: a killed 256 MiB file stops in well under a second)."""
    records = reading.records()
    header = next(records, None)
    writer = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile=header.profile if isinstance(header, Header) else "",
                 library=f"robotd/{__version__} salvage")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages, first, last = 0, None, None
    for record in itertools.chain(() if isinstance(header, Header | None) else (header,),
                                  records):
        if stop is not None and stop.is_set():
            raise _Stopped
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
        "source": source_name,
        "messages": str(messages),
        "bytes_dropped": str(reading.size - reading.good_bytes),
        "stopped_because": reading.error or "",
    })
    writer.finish()
    stream.flush()
    os.fsync(stream.fileno())
    return messages, first, last
