"""The e-stop latch kept across restarts, in ``<log.dir>/estop.json``.

The inbox holds the latch in memory, and the shipped unit restarts robotd by itself after a
crash or a watchdog kill: a latch pressed before it was gone, and a client still streaming
cmd_vel drove the robot again with nobody having released it. So the latch is written here
when it is set (at once: before the tick that acts on it) and when it is released (at the next
tick: a flood of e-stop and release pairs costs two writes a tick, not two a pair), and a start
restores it. A record that cannot be read starts the daemon latched too: an e-stop is only
ever ended by a release.

The write is a rename of a whole small file, without fsync: it survives the process (a crash,
a kill), not necessarily a power cut, which stops the motors anyway.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from robotd.inbox import EstopState

RECORD_NAME = "estop.json"
SOURCE_UNREADABLE = "robotd"
"""The latch's source when the record could not be read."""


class EstopRecord:
    """The latch on disk; ``restore()`` once at start, ``keep(state)`` on every change."""

    def __init__(self, directory: str | Path) -> None:
        self.path = Path(directory) / RECORD_NAME
        self._kept: bool | None = None  # the latched flag the file holds (None: not known)
        self.error: str | None = None  # why the last write failed (None: it did not)

    def restore(self) -> EstopState | None:
        """The latch of the previous run (None: released, or never latched here)."""
        try:
            text = self.path.read_text()
        except (FileNotFoundError, NotADirectoryError):  # no record: never latched here
            self._kept = False
            return None
        except OSError as exc:
            return self._unreadable(exc.strerror or str(exc))
        try:
            state = _state_from(json.loads(text))
        except (ValueError, TypeError) as exc:
            return self._unreadable(str(exc))
        self._kept = state.latched
        return state if state.latched else None

    def keep(self, state: EstopState) -> bool:
        """Write `state` if its latched flag is not what the file holds; False if that failed
        (``error`` says why; retried at the next change or call)."""
        if state.latched == self._kept:
            return True
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(state.to_dict()))
            os.replace(tmp, self.path)
        except OSError as exc:
            self.error = f"{self.path}: {exc.strerror or exc}"
            self._kept = None
            return False
        self._kept, self.error = state.latched, None
        return True

    def _unreadable(self, why: str) -> EstopState:
        self._kept = None
        return EstopState(True, time.time(), SOURCE_UNREADABLE,
                          f"the e-stop record {self.path} could not be read ({why})", 1)


def _state_from(data: Any) -> EstopState:
    """An EstopState from the record's JSON; ValueError or TypeError naming what is wrong."""
    if not isinstance(data, dict):
        raise TypeError(f"not an object: {data!r:.60}")
    latched = data.get("latched")
    if not isinstance(latched, bool):
        raise TypeError(f"latched is {latched!r:.60}, not true or false")
    since, source, reason = data.get("since"), data.get("source"), data.get("reason")
    presses = data.get("presses", 0)
    if since is not None and (isinstance(since, bool) or not isinstance(since, int | float)):
        raise TypeError(f"since is {since!r:.60}, not a time")
    for name, value in (("source", source), ("reason", reason)):
        if value is not None and not isinstance(value, str):
            raise TypeError(f"{name} is {value!r:.60}, not a string")
    if isinstance(presses, bool) or not isinstance(presses, int) or presses < 0:
        raise ValueError(f"presses is {presses!r:.60}, not a count")
    return EstopState(latched, None if since is None else float(since),
                      None if source is None else source[:200],
                      None if reason is None else reason[:500], presses)
