"""Helpers of ``SimBase`` that need no SimBase: the stable symlink, whether a client has the
pty's slave open, and how long the I/O thread may sleep."""

from __future__ import annotations

import contextlib
import errno
import os
import re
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


_PTS = re.compile(r"/dev/pts/[0-9]+")


def pty_link_state(link: Path) -> str:
    """What the symlink `link` points at, as a simulated base sees it:

    - ``"other"``: not a pty (``/dev/ttyACM0``, udev's ``/dev/robot-base``, ``/dev/null``):
      never a base's, never touched;
    - ``"gone"``: a pty that no longer exists (its base ended without removing it: SIGKILL);
    - ``"reused"``: a pty made after the link was (its number was given to a later pty, a
      terminal's say): the base the link was made for has gone;
    - ``"ours"``: a pty whose master this process holds (an earlier base of this process);
    - ``"held"``: a pty another process holds, made before the link: a live base's (or a
      ``socat pty,link=...``'s), never taken from it.
    """
    target = os.readlink(link)
    if not _PTS.fullmatch(target):
        return "other"
    try:
        pty = os.stat(target)
    except FileNotFoundError:
        return "gone"
    if _held_here(int(target.rsplit("/", 1)[1])):
        return "ours"
    # A pty's node is made when its master is opened; a base points its link at it after.
    if pty.st_ctime_ns > os.lstat(link).st_mtime_ns:
        return "reused"
    return "held"


def _held_here(index: int) -> bool:
    """This process holds the master of /dev/pts/`index` (fdinfo's tty-index)."""
    with contextlib.suppress(OSError):
        for fd in os.listdir("/proc/self/fd"):
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/self/fd/{fd}") not in ("/dev/ptmx", "/dev/pts/ptmx"):
                    continue
                with open(f"/proc/self/fdinfo/{fd}") as info:
                    if f"tty-index:\t{index}\n" in info.read():
                        return True
    return False


def check_link_path(link: Path) -> None:
    """The stable path may be made (or re-pointed): never over a file or a device that is not
    a symlink (a board's /dev/ttyACM0), nor over a symlink that is not a simulated base's
    (udev's /dev/robot-base -> ttyACM0) or is a live base's in another process; never a path
    that names no file."""
    if str(link) == "" or link.name in ("", ".", ".."):
        raise ValueError(f"link path {str(link)!r} names no file")
    if os.path.lexists(link):
        if not link.is_symlink():
            raise FileExistsError(errno.EEXIST, "exists and is not a symlink: the simulated "
                                  "base only replaces a link (of an earlier base)", str(link))
        state = pty_link_state(link)
        if state == "other":
            raise FileExistsError(
                errno.EEXIST, f"is a symlink to {os.readlink(link)}, not a simulated base's: "
                "refusing to replace it", str(link))
        if state == "held":
            raise FileExistsError(
                errno.EEXIST, f"is a symlink to {os.readlink(link)}, a pty another process "
                "has open (a simulated base still running?): refusing to replace it", str(link))
    if not link.parent.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(link.parent))


SIM_DIR_PREFIX = "robotd-sim-"  # robotd --sim's temporary directories (service.py makes them)


def sweep_stale_sim_dirs(link: Path) -> list[Path]:
    """When `link` lies in a ``robotd-sim-*`` directory (``robotd --sim`` without a
    ``link_path``), remove the sibling directories a killed robotd left: those of this user
    holding nothing but a ``robot-base`` link to a pty that is gone or was reused since
    (``pty_link_state``). A live daemon's link points at a pty it holds: it is kept, and so is
    a directory with anything else in it (or none: a base between unplug and replug). Returns
    the directories removed; never raises."""
    here = link.parent
    removed: list[Path] = []
    if not here.name.startswith(SIM_DIR_PREFIX):
        return removed
    with contextlib.suppress(OSError):
        for entry in here.parent.iterdir():
            if entry.name.startswith(SIM_DIR_PREFIX) and entry != here and _stale_dir(entry):
                with contextlib.suppress(OSError):
                    (entry / "robot-base").unlink()
                    entry.rmdir()
                    removed.append(entry)
    return removed


def _stale_dir(path: Path) -> bool:
    try:
        st = os.lstat(path)
        if not os.path.isdir(path) or os.path.islink(path) or st.st_uid != os.getuid():
            return False
        names = os.listdir(path)
        link = path / "robot-base"
        return (names == ["robot-base"] and link.is_symlink()
                and pty_link_state(link) in ("gone", "reused"))
    except OSError:
        return False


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
