"""Helpers of ``SimBase`` that need no SimBase: the stable symlink, whether a client has the
pty's slave open, and how long the I/O thread may sleep."""

from __future__ import annotations

import contextlib
import errno
import os
import select
from pathlib import Path

from .device import SimDevice

_MAX_IDLE = 0.010  # s, longest sleep of the I/O thread between two looks at the clock


def point_link(link: Path, pty_path: str) -> None:
    """Point `link` at `pty_path`. Atomic re-point: a client never sees the symlink missing
    during replug."""
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(pty_path, tmp)
    try:
        os.replace(tmp, link)
    except OSError:
        tmp.unlink()
        raise


def check_link_path(link: Path) -> None:
    """The stable path may be made (or re-pointed): never over a file or a device that is not
    a symlink (a board's /dev/ttyACM0), never a path that names no file."""
    if link.name in ("", ".", ".."):
        raise ValueError(f"link path {str(link)!r} names no file")
    if os.path.lexists(link) and not link.is_symlink():
        raise FileExistsError(errno.EEXIST, "exists and is not a symlink: the simulated base "
                              "only replaces a link (of an earlier base)", str(link))
    if not link.parent.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(link.parent))


def client_attached(master: int) -> bool:
    """Some fd of the pty's slave is open (only ours if we hold one): no POLLHUP on the master."""
    poller = select.poll()
    poller.register(master, select.POLLIN)
    return not any(events & select.POLLHUP for _, events in poller.poll(0))


def idle_timeout(device: SimDevice) -> float:
    """How long the real-time thread may sleep: until the device's next timer (a sample, the
    watchdog, a batch frame due between samples), at most :data:`_MAX_IDLE`; unpowered, no
    timer runs and it waits for a call, the stop or the idle bound."""
    if not device.powered:
        return _MAX_IDLE
    due = [device.next_telemetry_us]
    if not device.watchdog_tripped:
        due.append(device.last_command_us + device.watchdog_ms * 1000)
    batch_due = None if device.stall_telemetry else device.batcher.due_us()
    if batch_due is not None:
        due.append(batch_due)
    return min(_MAX_IDLE, max(0.0, (min(due) - device.sim_us) / 1e6))
