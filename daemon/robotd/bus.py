"""The Zenoh side of the daemon: session, keys, and the thread -> asyncio hand-off.

Keys: the table of :mod:`robotd.contract`, all under ``robot/<name>/`` (inputs are
subscribers, queries queryables, outputs publishers; ``alive`` is a liveliness token held while
the session is open).

Zenoh runs callbacks on its own threads. They do nothing but copy the payload and append an
:class:`Inbound` to a deque. ``cmd_vel`` samples (and an experiment's ``tune/alive``) wait
there for the tick, which calls :meth:`Bus.drain` first: the controller reads a velocity only
at its tick, each is stamped with its arrival (the inbox orders by it and refuses one from
before an e-stop's release), and a 10 Hz teleop then costs no wake-up of the loop of its own.
Any other sample or query, or a backlog of :data:`WAKE_BACKLOG` samples (a flood), wakes the
loop at once: the first such append after a wake-up schedules one
``loop.call_soon_threadsafe`` (a burst costs one wake-up), and the drain takes everything
queued. All parsing and validation happens on the asyncio loop, in the daemon's handler.

The session is opened in :meth:`Bus.open` and closed in :meth:`Bus.close` (call it in
``finally``). Never fork after opening it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from robotd.contract import INPUTS, OUTPUTS, QUERYABLES
from robotd.messages import MAX_PAYLOAD_BYTES, encode_json

if TYPE_CHECKING:
    from robotd.link_sections import ZenohSettings

log = logging.getLogger(__name__)

QUEUE_LIMIT = 4096
"""Inbound items waiting for the loop; beyond this, samples are dropped and counted. A stop
or an e-stop is never dropped: the newest of each is kept aside and handed over after the
queue, where it came."""

NEVER_DROPPED = ("stop", "estop")

QUERIES_WAITING_LIMIT = 16
"""Queries (config, status) waiting for the loop at most; more are answered "busy" on Zenoh's
thread. A config change costs the loop ~0.7 ms (merge, validation, a log record): 3000 sent
in 0.37 s had held it 4.3 s without a tick, and an e-stop behind them took 3.9 s to act."""

JSON = zenoh.Encoding.APPLICATION_JSON

WAITS_FOR_TICK = frozenset({"cmd_vel", "tune/alive"})
"""Inputs whose samples wait for the tick's :meth:`Bus.drain` instead of waking the loop: the
streams that come every tick or so and act only at one (teleop, an experiment's keep-alives).
Every other input changes state others see at once (a stop, the e-stop latch and its release,
a goal or tune and its answer)."""

PUT_WHEN_WATCHED = frozenset({"odom", "wheels", "sim/truth"})
"""Outputs put only while the matching listener says a subscriber matches: the streams of
every tick, where it saves an encoding and a put a tick. Zenoh tells a new match after it may
already have routed that subscriber's session's first command (measured: 163 commands of 300
sent right after a subscribe arrived before the listener spoke), so the rare outputs (events,
status) are always put: a refusal or an acceptance answering that command must not be lost."""

WAKE_BACKLOG = 32
"""Samples waiting that wake the loop anyway: a flood is parsed between ticks, as it comes,
not all inside the next tick before its motor command (a 1 kHz flood is 100 per tick)."""


@dataclass(slots=True)
class Inbound:
    """One sample or query handed from a Zenoh thread to the loop."""

    key: str
    """Short key: one of the contract's inputs or queryables."""
    payload: bytes | None
    """The payload, or None when it was too large to copy (``size`` tells how large)."""
    size: int
    received: float
    """time.monotonic() on arrival."""
    query: zenoh.Query | None = None


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """The session config: a JSON5 file if given, then the settings' mode/endpoints on top."""
    if settings.config_file is not None:
        cfg = zenoh.Config.from_file(str(settings.config_file))
    else:
        cfg = zenoh.Config()
    if settings.config_file is None or settings.mode_set:
        cfg.insert_json5("mode", json.dumps(settings.mode))
    if settings.config_file is None or settings.listen_set:
        cfg.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.config_file is None or settings.connect_set:
        cfg.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.config_file is None:
        cfg.insert_json5(
            "scouting/multicast/enabled", json.dumps(settings.multicast_scouting)
        )
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(settings.gossip_scouting))
    return cfg


@dataclass
class BusStats:
    received: dict[str, int] = field(default_factory=dict)
    dropped_queue_full: int = 0
    queries_refused_busy: int = 0
    oversized: int = 0
    publish_errors: int = 0
    wakeups: int = 0


class Bus:
    """One Zenoh session for one robot name. ``handler`` gets batches of :class:`Inbound`."""

    def __init__(
        self,
        settings: ZenohSettings,
        name: str,
        loop: asyncio.AbstractEventLoop,
        handler: Callable[[list[Inbound]], None],
        on_twin: Callable[[str, bool], None] | None = None,
    ) -> None:
        self.settings = settings
        self.prefix = f"robot/{name}/"
        self._loop = loop
        self._handler = handler
        self._on_twin = on_twin
        self._queue: deque[Inbound] = deque()
        self._lock = threading.Lock()
        self._wake_pending = False
        self._queries_waiting = 0  # queries among the queued items (QUERIES_WAITING_LIMIT)
        self._kept_past_full: dict[str, Inbound] = {}
        """The newest stop and e-stop that came while the queue was full (under the lock)."""
        self._input_keys = {short: zenoh.KeyExpr(self.key(short)) for short in INPUTS}
        self.stats = BusStats()
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._watched: dict[str, bool] = {}
        """Per output key: does any subscriber match it? Kept by Zenoh's matching listeners
        (on their threads), so a tick reads a bool instead of asking Zenoh."""
        self._entities: list[Any] = []
        self._closed = False
        self.zid = ""
        self._instances: set[str] = set()
        self._master = False
        self.twins: set[str] = set()
        """Other instances seen under this name while this daemon is the master."""

    def key(self, short: str) -> str:
        return self.prefix + short

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open the session and declare this instance's token and the watch on its twins
        (raises zenoh.ZError on failure). Nothing else until :meth:`declare`: a daemon that
        loses the election (:mod:`robotd.election`) must not obey or publish anything."""
        session = zenoh.open(zenoh_config(self.settings))
        self._session = session
        self.zid = str(session.zid())
        try:
            lv = session.liveliness()
            self._entities.append(lv.declare_token(self.key(f"instance/{self.zid}")))
            self._entities.append(lv.declare_subscriber(
                self.key("instance/*"), self._instance_callback, history=True))
        except BaseException:
            self.close()
            raise

    def connected(self) -> bool:
        """Whether any other Zenoh node is connected (no one connected: no twin can be seen)."""
        assert self._session is not None
        info = self._session.info
        return bool(list(info.peers_zid()) or list(info.routers_zid()))

    def instances(self) -> set[str]:
        """Zids of every instance token under this robot's name (this one's included)."""
        with self._lock:
            return set(self._instances)

    def alive_present(self, timeout: float = 0.2) -> bool:
        """Does some daemon already hold ``robot/<name>/alive``? (blocks up to ``timeout``)"""
        assert self._session is not None
        replies = self._session.liveliness().get(self.key("alive"), timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    def declare(self) -> None:
        """Declare the contract's subscribers, queryables, publishers and ``alive``: this
        daemon is the robot's master from now on."""
        session = self._session
        assert session is not None
        try:
            # One subscriber for every input: Zenoh calls each subscriber's callback on its
            # own thread, so samples one client put in order on two keys (a release, then an
            # e-stop) reached the queue in either order (259 of 1000 pairs inverted; one
            # subscriber, 0). Remote only: our own outputs under the prefix are not inputs.
            self._entities.append(session.declare_subscriber(
                self.key("**"), self._sample_callback, allowed_origin=zenoh.Locality.REMOTE))
            for short in QUERYABLES:
                self._entities.append(
                    session.declare_queryable(
                        self.key(short), self._query_callback(short), complete=True
                    )
                )
            for short in OUTPUTS:
                # Remote only, as the inputs' subscriber: that one, under the same prefix,
                # would otherwise count as a match of every output.
                pub = session.declare_publisher(self.key(short), encoding=JSON,
                                                allowed_destination=zenoh.Locality.REMOTE)
                self._publishers[short] = pub
                self._entities.append(
                    pub.declare_matching_listener(self._matching_callback(short))
                )
                # Read after the listener is declared, kept only if the listener has not
                # spoken yet: its value is newer, and any later change is an event of its own.
                self._watched.setdefault(short, pub.matching_status.matching)
            self._entities.append(session.liveliness().declare_token(self.key("alive")))
        except BaseException:
            self.close()
            raise
        with self._lock:
            self._master = True
            # Tokens that came during the election were only recorded: announced now, or a
            # twin that met this one within the election's window would go unreported.
            seen = sorted(self._instances - {self.zid})
        if self._on_twin is not None:
            for zid in seen:
                self._loop.call_soon(self._twin, zid, True)

    def close(self) -> None:
        """Answer pending queries, undeclare, close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        while self._queue:
            item = self._queue.popleft()
            if item.query is not None:
                self.reply_err(item.query, {"error": "daemon shutting down"})
        if self._session is not None:
            try:
                self._session.close()
            except zenoh.ZError as exc:  # already closed by the runtime at exit
                log.debug("closing zenoh session: %s", exc)
        self._publishers.clear()
        self._watched.clear()
        self._entities.clear()

    # ------------------------------------------------------------ inbound (Zenoh threads)

    def _sample_callback(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        short = key[len(self.prefix):] if key.startswith(self.prefix) else None
        if short in self._input_keys:
            self._enqueue(short, sample.payload, None)
            return
        # A put on a wildcard (robot/*/estop: every robot's e-stop) reaches each input it
        # names, as each input's own subscriber had taken it; another daemon's outputs none.
        expr = sample.key_expr
        for short, input_key in self._input_keys.items():
            if expr.intersects(input_key):
                self._enqueue(short, sample.payload, None)

    def _instance_callback(self, sample: zenoh.Sample) -> None:
        zid = str(sample.key_expr).rsplit("/", 1)[-1]
        appeared = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if appeared:
                self._instances.add(zid)
            else:
                self._instances.discard(zid)
            announce = self._master and zid != self.zid and self._on_twin is not None
        if announce:
            with contextlib.suppress(RuntimeError):  # loop closed: shutting down
                self._loop.call_soon_threadsafe(self._twin, zid, appeared)

    def _twin(self, zid: str, appeared: bool) -> None:
        if appeared:
            self.twins.add(zid)
        else:
            self.twins.discard(zid)
        assert self._on_twin is not None
        self._on_twin(zid, appeared)

    def _matching_callback(self, short: str) -> Callable[[zenoh.MatchingStatus], None]:
        def callback(status: zenoh.MatchingStatus) -> None:
            self._watched[short] = status.matching

        return callback

    def _query_callback(self, short: str) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._enqueue(short, query.payload, query)

        return callback

    def _enqueue(self, short: str, zbytes: zenoh.ZBytes | None, query: zenoh.Query | None) -> None:
        size = len(zbytes) if zbytes is not None else 0
        # Copy only what may be parsed; an oversized payload is rejected by size alone.
        if zbytes is None:
            payload: bytes | None = b"" if query is None else None
        elif size > MAX_PAYLOAD_BYTES:
            payload = None
        else:
            payload = zbytes.to_bytes()
        item = Inbound(short, payload, size, time.monotonic(), query)
        with self._lock:
            if len(self._queue) >= QUEUE_LIMIT:
                if short in NEVER_DROPPED and query is None:
                    self._kept_past_full[short] = item
                    return  # a wake-up is pending: the queue is full
                self.stats.dropped_queue_full += 1
                if query is not None:
                    self.reply_err(query, {"error": "daemon overloaded, query dropped"})
                return
            if query is not None:
                if self._queries_waiting >= QUERIES_WAITING_LIMIT:
                    self.stats.queries_refused_busy += 1
                    self.reply_err(query, {"error": f"daemon busy: {QUERIES_WAITING_LIMIT} "
                                           "queries waiting; ask again"})
                    return
                self._queries_waiting += 1
            self._queue.append(item)
            schedule = not self._wake_pending and (
                short not in WAITS_FOR_TICK or query is not None
                or len(self._queue) >= WAKE_BACKLOG)
            if schedule:
                self._wake_pending = True
        if schedule:
            with contextlib.suppress(RuntimeError):  # loop closed: shutting down
                self._loop.call_soon_threadsafe(self._wake)

    # ------------------------------------------------------------ inbound (loop)

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
        self.stats.wakeups += 1
        self.drain()

    def drain(self) -> None:
        """Hand everything queued to the handler, in arrival order (the tick calls this)."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
            self._queries_waiting = 0
            if self._kept_past_full:  # after the queue: they came after all of it
                items += sorted(self._kept_past_full.values(), key=lambda it: it.received)
                self._kept_past_full.clear()
        for item in items:
            self.stats.received[item.key] = self.stats.received.get(item.key, 0) + 1
        if items:
            self._handler(items)

    # ------------------------------------------------------------ outbound (loop)

    def publish(self, short: str, payload: Mapping[str, Any]) -> None:
        """Publish one JSON payload on an output key; never raises (counted instead).

        A stream of every tick (:data:`PUT_WHEN_WATCHED`) is not encoded or put while no
        subscriber matches it (Zenoh tracks its publishers' matching subscribers, across
        routers too, and tells each change to a listener): a key nobody watches costs two
        dict lookups, not a JSON encoding and a put, per tick. Asking Zenoh instead costs ~60
        µs per key at 10 Hz, cold."""
        if short in PUT_WHEN_WATCHED and not self._watched.get(short):
            return
        pub = self._publishers.get(short)
        if pub is None:
            return
        try:
            pub.put(encode_json(payload))
        except (zenoh.ZError, ValueError, TypeError) as exc:
            self.stats.publish_errors += 1
            log.debug("publish %s failed: %s", short, exc)

    def reply(self, query: zenoh.Query, payload: Mapping[str, Any], short: str = "config") -> None:
        try:
            query.reply(self.key(short), json.dumps(payload, allow_nan=False), encoding=JSON)
        except (zenoh.ZError, ValueError, TypeError) as exc:
            self.stats.publish_errors += 1
            log.debug("query reply failed: %s", exc)
        finally:
            _drop(query)

    def reply_err(self, query: zenoh.Query, payload: Mapping[str, Any]) -> None:
        try:
            query.reply_err(json.dumps(payload, allow_nan=False), encoding=JSON)
        except (zenoh.ZError, ValueError, TypeError) as exc:
            self.stats.publish_errors += 1
            log.debug("query reply_err failed: %s", exc)
        finally:
            _drop(query)


def _drop(query: zenoh.Query) -> None:
    # Finalizes the query now, so the querier gets its answer without waiting for GC.
    with contextlib.suppress(Exception):  # already dropped
        query.drop()


def describe_endpoints(settings: ZenohSettings) -> str:
    if settings.config_file is not None and not settings.listen_set:
        return f"Zenoh config {Path(settings.config_file)}"
    listen = ", ".join(settings.listen) or "nothing"
    connect = ", ".join(settings.connect)
    text = f"Zenoh {settings.mode} listening on {listen}"
    return text + (f", connecting to {connect}" if connect else "")
