"""The daemon (tests.daemon_harness) against a simulated base, and a Zenoh client of it.

The test owns the simulated base (``SimBase`` in this process, so ground truth is at hand) and
starts ``python -m robotd --port <sim path>``: the same code path as a robot on /dev/ttyACM0.
Zenoh: the daemon listens on a free loopback port, the client connects to it in client mode,
no scouting.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from tests.daemon_harness import STARTUP_TIMEOUT, Robotd, running_robotd, wait_for

from .helpers import client_config


@dataclass
class Recorder:
    """Every message seen on one key, with its arrival time (monotonic)."""

    items: list[tuple[float, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, value: Any) -> None:
        with self.lock:
            self.items.append((time.monotonic(), value))

    def snapshot(self) -> list[tuple[float, Any]]:
        with self.lock:
            return list(self.items)

    def latest(self) -> Any:
        with self.lock:
            return self.items[-1][1] if self.items else None

    def since(self, t: float) -> list[Any]:
        return [v for ts, v in self.snapshot() if ts >= t]

    def __len__(self) -> int:
        with self.lock:
            return len(self.items)


class Client:
    """A third-party Zenoh client of one robot."""

    def __init__(self, endpoint: str, name: str) -> None:
        self.prefix = f"robot/{name}/"
        self.session = zenoh.open(client_config(endpoint))
        self.rec: dict[str, Recorder] = {}
        self._subs = []
        for key in ("odom", "wheels", "status", "events"):
            rec = self.rec[key] = Recorder()
            self._subs.append(
                self.session.declare_subscriber(self.prefix + key, self._callback(rec))
            )

    @staticmethod
    def _callback(rec: Recorder) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            rec.add(json.loads(sample.payload.to_bytes()))

        return cb

    def close(self) -> None:
        self.session.close()

    def alive(self) -> bool:
        replies = list(self.session.liveliness().get(self.prefix + "alive", timeout=1.0))
        return any(r.ok is not None for r in replies)

    def put(self, key: str, payload: bytes | dict[str, Any]) -> None:
        raw = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        self.session.put(self.prefix + key, raw)

    def config(self, payload: bytes | dict[str, Any] | None = None) -> tuple[bool, Any]:
        """(ok, decoded reply) of a config query."""
        kwargs: dict[str, Any] = {"timeout": 5.0}
        if payload is not None:
            kwargs["payload"] = (
                payload if isinstance(payload, bytes) else json.dumps(payload).encode()
            )
        replies = list(self.session.get(self.prefix + "config", **kwargs))
        assert len(replies) == 1, f"expected one reply, got {len(replies)}"
        r = replies[0]
        if r.ok is not None:
            return True, json.loads(r.ok.payload.to_bytes())
        return False, json.loads(r.err.payload.to_bytes())

    def events_since(self, t: float, kind: str | None = None) -> list[dict[str, Any]]:
        return [e for e in self.rec["events"].since(t) if kind is None or e["kind"] == kind]

    def wait_event(self, kind: str, after: float, timeout: float = 5.0) -> dict[str, Any]:
        return wait_for(lambda: next(iter(self.events_since(after, kind)), None), timeout)

    def drive(self, linear: float, angular: float, seconds: float, rate: float = 20.0) -> None:
        """Publish cmd_vel at ``rate`` Hz for ``seconds`` (holding the deadman)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.put("cmd_vel", {"linear": linear, "angular": angular})
            time.sleep(1.0 / rate)

    def wait_ticks(self, n: int, timeout: float = 10.0) -> dict[str, Any]:
        """The odom of the ``n``-th control tick after the latest one seen (a hold measured in
        the daemon's ticks, not in wall time: a loaded machine ticks late, never fewer)."""
        first = self.rec["odom"].latest()["tick"]

        def ticked() -> Any:
            odom = self.rec["odom"].latest()
            return odom if odom["tick"] >= first + n else None

        return wait_for(ticked, timeout)

    def wait_mode(self, mode: str, timeout: float = 5.0) -> dict[str, Any]:
        def ok() -> Any:
            odom = self.rec["odom"].latest()
            return odom if odom is not None and odom["mode"] == mode else None

        return wait_for(ok, timeout)


@contextlib.contextmanager
def running_daemon(tmp: Path, serial_port: str | None, *args: str, name: str = "bot",
                   env: dict[str, str] | None = None, link_up: bool = True,
                   ) -> Iterator[tuple[Robotd, Client]]:
    """A ready daemon (``--sim`` when ``serial_port`` is None) with a connected client that has
    seen its first odom, and the link up unless ``link_up=False``."""
    with running_robotd(tmp, *args, name=name, port=serial_port, env=env,
                        link_up=False) as daemon:
        # READY=1 came after the first tick: the daemon's listener is up, connecting works.
        client = Client(daemon.endpoint, name)
        try:
            wait_for(lambda: len(client.rec["odom"]) > 0 or not daemon.alive(), STARTUP_TIMEOUT)
            assert daemon.alive(), f"daemon exited:\n{daemon.stderr()}"
            if link_up:
                def up() -> bool:
                    status = client.rec["status"].latest()
                    return status is not None and status["link"]["state"] == "up"

                wait_for(up, STARTUP_TIMEOUT, what=f"link up\n{daemon.stderr()[-3000:]}")
            yield daemon, client
        finally:
            client.close()
