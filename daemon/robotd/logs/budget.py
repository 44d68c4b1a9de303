"""The log directory's disk budget: delete the oldest finished logs to stay within it.

Two limits (``[log] max_total_bytes`` and ``min_free_bytes``): the daemon's logs together take
at most ``max_total_bytes``, and the file system keeps at least ``min_free_bytes`` free. When
either is crossed, finished ``robotd-*.mcap`` files go, oldest first (by the UTC time in their
name), until both hold again or none is left; but for free space only when deleting them all
could bring it back (a disk something else filled keeps the logs, and logging stays off).
The file being written is never deleted (it counts towards the total); nor is anything else
in the directory (a symlink under a log's name included: it is neither counted nor followed;
a salvage's temporary ``*.mcap.salvage`` neither), nor a file being salvaged.
Only the writer thread of :class:`robotd.logs.sink.McapLogSink` calls this.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
from collections.abc import Callable, Collection
from pathlib import Path
from typing import NamedTuple

from robotd.logs import ACTIVE_SUFFIX

_NAME = re.compile(r"^robotd-(\d{8}T\d{6}Z)(?:-(\d+))?(\.recovered(?:-\d+)?)?\.mcap$")


class Budget(NamedTuple):
    max_total_bytes: int
    min_free_bytes: int


class Usage(NamedTuple):
    """What the directory holds after :func:`enforce`."""

    total_bytes: int
    """Our logs (finished and being written), bytes."""
    free_bytes: int
    """Free on the file system, bytes (for an unprivileged process)."""
    deleted: tuple[tuple[Path, int], ...]
    """(file, size) deleted this time, oldest first."""
    kept_bytes: int = 0
    """Finished logs left that deleting would not have freed enough (something else fills the
    disk), bytes; 0 when none are left, or none had to go."""

    def within(self, budget: Budget) -> bool:
        return self.total_bytes <= budget.max_total_bytes and \
            self.free_bytes >= budget.min_free_bytes


def _age(path: Path) -> tuple[str, int, str]:
    m = _NAME.match(path.name)
    assert m is not None
    return m.group(1), int(m.group(2) or 0), path.name


def finished_logs(directory: Path) -> list[Path]:
    """The daemon's finished log files in `directory`, oldest first: regular files only (a
    symlink under a log's name is not ours to count or delete)."""
    return sorted((p for p in directory.glob("robotd-*.mcap")
                   if _NAME.match(p.name) and _size(p) is not None), key=_age)


def _size(path: Path) -> int | None:
    """The size of a regular file, not followed through a link; None for anything else or a
    file that cannot be looked at (gone, a symlink loop, no permission)."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return st.st_size if stat.S_ISREG(st.st_mode) else None


def enforce(directory: Path, budget: Budget, *, keep_prefixes: Collection[str] = (),
            on_delete: Callable[[Path, int], None] | None = None) -> Usage:
    """Delete the oldest finished logs until `budget` holds (see the module doc). A file whose
    name starts with one of `keep_prefixes` is kept (a salvage writes it). OSError from
    listing the directory or reading its free space goes up; a file that cannot be deleted
    is skipped."""
    files = finished_logs(directory)
    sizes = {p: _size(p) or 0 for p in files}
    active = 0
    for p in directory.glob(f"robotd-*{ACTIVE_SUFFIX}"):
        size = _size(p) or 0
        stem = next((k for k in keep_prefixes if p.name.startswith(k)), None)
        if stem is not None:
            # Being salvaged: its output is a temporary (*.mcap.salvage, not counted) until
            # whole, then renamed; from then until the leftover goes the output (counted with
            # the finished logs) copies it, so the two count once, as the larger (a 256 MiB
            # leftover had counted twice, and old logs the budget did not ask for went).
            size = max(0, size - sum(n for q, n in sizes.items() if q.name.startswith(stem)))
        active += size
    total = active + sum(sizes.values())
    free = shutil.disk_usage(directory).free
    deletable = [p for p in files if not any(p.name.startswith(k) for k in keep_prefixes)]
    # Free space that deleting every log could not bring back (something else filled the
    # disk) deletes none for it: each retry had deleted the newest log, the crash log salvaged
    # at start-up too, and logging stayed off anyway.
    free_reachable = free + sum(sizes[p] for p in deletable) >= budget.min_free_bytes
    deleted: list[tuple[Path, int]] = []
    for path in deletable:
        if total <= budget.max_total_bytes and (free >= budget.min_free_bytes
                                                or not free_reachable):
            break
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError:
            continue
        size = sizes[path]
        total -= size
        free += size
        deleted.append((path, size))
        if on_delete is not None:
            on_delete(path, size)
    if deleted:  # what the file system says now (blocks, not sizes)
        free = shutil.disk_usage(directory).free
    gone = {p for p, _ in deleted}
    kept = 0 if free_reachable else sum(sizes[p] for p in deletable if p not in gone)
    return Usage(total, free, tuple(deleted), kept)
