"""Following a live robotd from robotctl: the newest odom, wheels and sim/truth, and events.

Zenoh calls back on its own threads: the callbacks only store (under a lock) or queue; the
command reads on its own thread. Used by ``check`` and ``calibrate``.
"""

from __future__ import annotations

import argparse
import json
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from robotctl.cli import CommandFailed
from robotctl.session import key


def _decode(sample: Any) -> Any:
    try:
        return json.loads(sample.payload.to_bytes())
    except ValueError:
        return None


class Watch:
    """Subscriptions to a robot's outputs; use as a context manager (undeclared on exit)."""

    TOPICS = ("odom", "wheels", "sim/truth")

    def __init__(self, session: Any, args: argparse.Namespace) -> None:
        self._session, self._args = session, args
        self._lock = threading.Lock()
        self._latest: dict[str, dict[str, Any]] = {}
        self._seq: dict[str, int] = dict.fromkeys(self.TOPICS, 0)
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self._subs: list[Any] = []
        self._recording: dict[str, list[dict[str, Any]]] | None = None

    def __enter__(self) -> Watch:
        for topic in self.TOPICS:
            self._subs.append(self._session.declare_subscriber(
                key(self._args, topic), self._store(topic)))
        self._subs.append(self._session.declare_subscriber(
            key(self._args, "events"), self._event))
        return self

    def __exit__(self, *exc: object) -> None:
        for sub in self._subs:
            sub.undeclare()

    def _store(self, topic: str) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            msg = _decode(sample)
            if isinstance(msg, dict):
                with self._lock:
                    self._latest[topic] = msg
                    self._seq[topic] += 1
                    if self._recording is not None:
                        self._recording[topic].append(msg)
        return callback

    def record(self) -> None:
        """Keep every message from now on (for a plot), until ``recorded()``."""
        with self._lock:
            self._recording = {t: [] for t in self.TOPICS}

    def recorded(self) -> dict[str, list[dict[str, Any]]]:
        with self._lock:
            out, self._recording = self._recording or {}, None
        return out

    def _event(self, sample: Any) -> None:
        msg = _decode(sample)
        if isinstance(msg, dict):
            self.events.put(msg)

    def latest(self, topic: str) -> dict[str, Any] | None:
        with self._lock:
            return self._latest.get(topic)

    def fresh(self, topic: str, timeout: float) -> dict[str, Any]:
        """The next message on ``topic`` (one newer than now), or CommandFailed."""
        with self._lock:
            seq = self._seq[topic]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self._seq[topic] > seq:
                    return self._latest[topic]
            time.sleep(0.01)
        raise CommandFailed(f"no {key(self._args, topic)} within {timeout} s")

    def truth(self, timeout: float = 1.0) -> tuple[float, float, float]:
        msg = self.fresh("sim/truth", timeout)
        try:
            return float(msg["x"]), float(msg["y"]), float(msg["theta"])
        except (KeyError, TypeError, ValueError):
            raise CommandFailed(f"malformed {key(self._args, 'sim/truth')}: {msg!r}") from None

    def pose(self, timeout: float = 1.0) -> tuple[float, float, float]:
        """The odometry's pose from the next odom message."""
        msg = self.fresh("odom", timeout)
        try:
            return float(msg["x"]), float(msg["y"]), float(msg["theta"])
        except (KeyError, TypeError, ValueError):
            raise CommandFailed(f"malformed {key(self._args, 'odom')}: {msg!r}") from None

    def counts(self, timeout: float = 1.0) -> tuple[int, int]:
        msg = self.fresh("wheels", timeout)
        try:
            return int(msg["left"]["counts"]), int(msg["right"]["counts"])
        except (KeyError, TypeError, ValueError):
            raise CommandFailed(f"malformed {key(self._args, 'wheels')}: {msg!r}") from None

    def settled(self, timeout: float = 3.0, speed: float = 0.05) -> None:
        """Wait until both wheels stand still (two calm wheels messages in a row)."""
        deadline = time.monotonic() + timeout
        calm = 0
        while calm < 2:
            if time.monotonic() > deadline:
                raise CommandFailed(f"the wheels did not come to rest within {timeout} s")
            msg = self.fresh("wheels", 1.0)
            try:
                still = all(abs(float(msg[s]["measured"])) <= speed for s in ("left", "right"))
            except (KeyError, TypeError, ValueError):
                still = False
            calm = calm + 1 if still else 0

    def drain_events(self) -> None:
        while True:
            try:
                self.events.get_nowait()
            except queue.Empty:
                return

    def next_event(self, timeout: float) -> dict[str, Any] | None:
        try:
            return self.events.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None
