"""A salvage's output while it is written: ``<output>.salvage``, locked by its writer, renamed
onto ``<output>`` only once whole and on disk (:func:`robotd.logs.salvage.salvage`).

Apart from the salvage (and its MCAP reader) so that the sink's start-up can clear the stale
temporaries a killed salvage left without importing it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
from pathlib import Path
from typing import IO

from robotd.logs import SALVAGE_SUFFIX


def temporary_path(target: Path) -> Path:
    """Where the salvage into `target` writes until it is whole."""
    return target.with_name(target.name + SALVAGE_SUFFIX)


def remove_stale(temporary: Path) -> bool:
    """Remove a salvage's temporary that nobody writes any more (its salvage was killed or
    stopped): True once it is gone. One whose writer holds its lock (a live salvage, of another
    robotd sharing the directory) is kept, as is anything but a regular file."""
    try:
        fd = os.open(temporary, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return True
    except OSError:  # a symlink (ELOOP), no permission: not ours to remove
        return False
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        except OSError:  # a file system without locks (ENOLCK): nobody can hold one
            pass
        try:
            now = os.lstat(temporary)
        except FileNotFoundError:
            return True
        if (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
            return False  # renamed onto its output and a new one begun meanwhile: not stale
        os.unlink(temporary)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def reserve(target: Path) -> IO[bytes]:
    """Create and lock `target`'s temporary (replacing a stale one): FileExistsError when a
    live salvage writes it."""
    temporary = temporary_path(target)
    for _attempt in range(2):
        try:
            fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            if not remove_stale(temporary):
                raise
            continue
        # Held until the rename: remove_stale() at another start tells a live one by it.
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return os.fdopen(fd, "wb")
    raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(temporary))


def publish(temporary: Path, target: Path) -> None:
    """Put the whole temporary under `target`, never over a file that appeared there since the
    salvage began (FileExistsError): a hard link refuses an existing name, where a rename
    replaces it (`recover -o` had replaced a file made meanwhile)."""
    try:
        os.link(temporary, target, follow_symlinks=False)
    except FileExistsError:
        raise
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EMLINK):
            raise
        # A file system without hard links (a vfat stick): the name is looked at again and
        # the temporary renamed, leaving only that instant for a file to appear.
        if os.path.lexists(target):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(target)) from None
        os.replace(temporary, target)
        return
    os.unlink(temporary)


def fsync_directory(directory: Path) -> None:
    """Make a rename in `directory` durable (before the sink removes the source)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
