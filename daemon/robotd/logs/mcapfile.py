"""One MCAP log file being written: its name, metadata, channels, flush and finish.

Only the writer thread of :class:`robotd.logs.sink.McapLogSink` touches an :class:`OpenFile`;
every OSError goes up to it (it turns logging off).
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import json
import os
import platform
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, IndexType, Writer

from robotd import __version__
from robotd.logs import ACTIVE_SUFFIX, METADATA_NAME

JsonSchema = dict[str, Any]

PERMISSIVE_SCHEMA: tuple[str, JsonSchema] = (
    "robotd.Unknown",
    {"title": "robotd.Unknown", "description": "topic without a declared schema"},
)
# Chunks are closed by time (flush), this is only a cap for bursts.
CHUNK_SIZE_CAP = 4 * 2**20


def log_file_name(stamp_ns: int) -> str:
    """``robotd-<UTC time>`` (no suffix), e.g. robotd-20261213T063000Z."""
    moment = datetime.fromtimestamp(stamp_ns / 1e9, tz=UTC)
    return f"robotd-{moment:%Y%m%dT%H%M%SZ}"


def unique_stem(directory: Path, stem: str) -> str:
    """`stem`, or `stem-1`, `stem-2`... so that neither .mcap nor .mcap.active exists."""
    for n in itertools.count():
        candidate = stem if n == 0 else f"{stem}-{n}"
        if not (directory / f"{candidate}.mcap").exists() and not (
            directory / f"{candidate}{ACTIVE_SUFFIX}"
        ).exists():
            return candidate
    raise AssertionError("unreachable")


def metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: non-strings are stored as JSON."""
    return {
        str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
        for k, v in metadata.items()
    }


class OpenFile:
    """``<stem>.mcap.active`` while written, renamed to ``<stem>.mcap`` by :meth:`finish`."""

    def __init__(self, directory: Path, stem: str, metadata: Mapping[str, str],
                 *, index: int, opened_ns: int, fsync: bool, profile: Any = None,
                 message_index: bool = False) -> None:
        """``profile``: None for JSON channels, else the encoder of another profile
        (robotd.ros2.log_profile.Ros2LogProfile): its MCAP profile and channel specs.

        ``message_index``: write a message index after each chunk. Without, the summary still
        indexes every chunk by time and channel (chunks are 1 s), which is what readers seek by;
        the message index, 16 bytes per record and never compressed, was a fifth of the file."""
        self.active = directory / f"{stem}{ACTIVE_SUFFIX}"
        self.final = directory / f"{stem}.mcap"
        self._fsync = fsync
        self.profile = profile
        self.stream = self.active.open("xb")
        # Held while the file is written (the descriptor's, released when it closes): salvage
        # skips a locked .active, another robotd's live file in a shared directory. A file
        # system without locks (ENOLCK) is still written to; only that guard is lost.
        with contextlib.suppress(OSError):
            fcntl.flock(self.stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        try:
            indexes = IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA
            self.writer = Writer(
                self.stream, chunk_size=CHUNK_SIZE_CAP, compression=CompressionType.ZSTD,
                # rosbag2's readers (and rosbags) want message indexes: another profile has them.
                index_types=indexes | IndexType.MESSAGE
                if message_index or profile is not None else indexes,
            )
            self.writer.start(profile="" if profile is None else profile.mcap_profile,
                              library=f"robotd/{__version__}")
            self.writer.add_metadata(METADATA_NAME, {
                **metadata,
                "robotd_version": __version__,
                "mcap_version": version("mcap"),
                "python": platform.python_version(),
                "host": platform.node(),
                "file_index": str(index),
                "opened_ns": str(opened_ns),
            })
            self.stream.flush()
        except Exception:  # a full disk: leave no empty .active behind
            self.flushed = 0
            self.close()
            raise
        self.channels: dict[str, int] = {}
        self.first_log_time: int | None = None
        self.messages = 0
        self.flushed = 0
        """Messages on disk in whole chunks (what a salvage would find)."""

    def size(self) -> int:
        return self.stream.tell()

    def add(self, topic: str, schema: tuple[str, JsonSchema] | None, data: bytes,
            log_time_ns: int, sequence: int) -> None:
        """Add one record; `schema` names the JSON record's schema, None with a profile."""
        channel = self.channels.get(topic)
        if channel is None and self.profile is not None:
            spec = self.profile.channel(topic)
            channel = self.writer.register_channel(
                topic, spec.message_encoding,
                self.writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data),
                spec.metadata,
            )
            self.channels[topic] = channel
        if channel is None:
            assert schema is not None, f"{topic}: a JSON record needs its schema"
            name, body = schema
            schema_id = self.writer.register_schema(
                name, "jsonschema", json.dumps(body, sort_keys=True).encode()
            )
            channel = self.writer.register_channel(topic, "json", schema_id)
            self.channels[topic] = channel
        self.writer.add_message(
            channel, log_time=log_time_ns, data=data, publish_time=log_time_ns,
            sequence=sequence,
        )
        self.messages += 1
        if self.first_log_time is None:
            self.first_log_time = log_time_ns

    def flush(self) -> int:
        """Write the open chunk whatever its size (what bounds a crash's loss). -> size"""
        self.writer.flush()
        self.stream.flush()
        if self._fsync:
            os.fsync(self.stream.fileno())
        self.flushed = self.messages
        return self.size()

    def finish(self) -> int:
        """Summary, index, footer; rename .active -> .mcap. -> size"""
        self.writer.finish()
        self.stream.flush()
        if self._fsync:
            os.fsync(self.stream.fileno())
        size = self.size()
        # Renamed while the lock is held: a salvage that waits for the lock then finds the
        # .active gone, never a finished file under the name it would write.
        os.replace(self.active, self.final)
        self.stream.close()
        return size

    def close(self) -> None:
        """Give up on the file (an error): it stays .active, for salvage, unless nothing of
        it reached the disk (a full disk: no empty .active left behind)."""
        with contextlib.suppress(Exception):
            self.stream.close()
        if self.flushed == 0:
            with contextlib.suppress(OSError):
                self.active.unlink()
