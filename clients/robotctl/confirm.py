"""Did the daemon obey? Confirmation of a command from what the daemon itself publishes.

Zenoh's put succeeds whether anyone listens or not (and a secured router may deny it silently),
so robotctl confirms each command by watching the daemon's own answer: the ``odom`` stream's
mode and command, ``events`` (a refusal names the key), or ``status``. Nothing seen within the
bound: the command failed, with the reason.
"""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Callable
from typing import Any

CONFIRM_TIMEOUT_S = 1.5
"""Odometry comes every 100 ms: a daemon that obeys shows it well within this."""


class Watch:
    """Subscribed to a robot's ``odom`` and ``events`` while open (a context manager)."""

    def __init__(self, session: Any, prefix: str) -> None:
        self._session = session
        self._prefix = prefix
        self.odoms: queue.Queue[dict[str, Any]] = queue.Queue()
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self._subs: list[Any] = []
        self.last_odom: dict[str, Any] | None = None
        self.last_odom_at = time.monotonic()
        self.kinds_seen: set[str] = set()

    def __enter__(self) -> Watch:
        for leaf, q in (("odom", self.odoms), ("events", self.events)):
            self._subs.append(self._session.declare_subscriber(
                self._prefix + leaf, lambda s, q=q: q.put(_json(s))))
        return self

    def __exit__(self, *exc: object) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()

    def refusal(self, key: str) -> str | None:
        """The text of a ``rejected`` event for ``key`` seen since the last call, if any."""
        found = None
        while not self.events.empty():
            event = self.events.get_nowait()
            self.kinds_seen.add(str(event.get("kind")))
            if event.get("kind") == "rejected" and event.get("key") == key:
                found = str(event.get("text"))
        return found

    def drain_odom(self) -> dict[str, Any] | None:
        while not self.odoms.empty():
            self.last_odom = self.odoms.get_nowait()
            self.last_odom_at = time.monotonic()
        return self.last_odom

    def silent_for(self) -> float:
        """Seconds since the last odom (the daemon ticks every 100 ms)."""
        return time.monotonic() - self.last_odom_at

    def until(self, obeyed: Callable[[dict[str, Any]], bool], key: str,
              timeout: float = CONFIRM_TIMEOUT_S, accepted: str | None = None) -> str | None:
        """Wait until an odom satisfies ``obeyed`` (or an event of kind ``accepted`` comes):
        None, or why not (a refusal, silence)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            refused = self.refusal(key)
            if refused is not None:
                return refused
            if accepted in self.kinds_seen:
                return None
            try:
                odom = self.odoms.get(timeout=0.05)
            except queue.Empty:
                continue
            self.last_odom, self.last_odom_at = odom, time.monotonic()
            if obeyed(odom):
                return None
        odom = self.last_odom
        if odom is None:
            return (f"no odometry from the daemon within {timeout} s: it is not running, or "
                    "this session may not subscribe to it")
        return (f"the daemon did not obey within {timeout} s (mode {odom.get('mode')!r}); "
                "is this session allowed to publish on the robot's keys?")


def _json(sample: Any) -> dict[str, Any]:
    try:
        value = json.loads(sample.payload.to_bytes())
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}
