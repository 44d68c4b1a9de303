"""The web console's server: the page and its WebSocket on one port, in the daemon's loop.

``websockets`` serves both: plain GETs of the page's files are answered from memory by
``process_request``, ``/ws`` upgrades to the socket. Every command of a page goes through the
daemon's :class:`~robotd.commands.CommandPort` as source ``web`` (the same deadman, limits,
e-stop latch and priorities as any other source); this module only checks the wire format,
the token and the rate, and sends each tick, status and event to the pages that are listening.

A page that drops while it was moving the robot (a cmd_vel or goal not followed by a stop) gets
a stop on its behalf: at once when its socket closes, and within :data:`SILENT_PAGE_S` (and a
tick) when it vanishes without closing it (a goal has no deadman). That bound is the console's
own, from the bytes that arrive (a live page answers the library's pings every second): the
library's keepalive waits, unbounded, for a page's unsent data to drain before its ping, and a
page that vanished while behind never drains.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import secrets
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from robotd.commands import owes_stop
from robotd.frontends import FrontEndError
from robotd.listen import parse_listen
from robotd.web import protocol as wire
from robotd.web.address import access_token, check_request
from robotd.web.static import SECURITY_HEADERS, SOCKET_PATH, StaticFile, load_files

if TYPE_CHECKING:
    from robotd.frontends import FrontEndContext
    from robotd.snapshot import Snapshot

SOURCE = "web"
PING_INTERVAL_S = 1.0
PING_TIMEOUT_S = 2.0
"""A page that answers no ping for this long after one is gone (a phone out of range, a
half-open connection): its socket is closed, and if it was moving the robot, stopped. Goals
have no deadman (only a progress check), so this bounds how long a vanished page's goal runs
on (~4 s with the close timeout)."""
SILENT_PAGE_S = PING_INTERVAL_S + PING_TIMEOUT_S
"""A page from which no byte came for this long (not even a pong) is gone: stopped if it was
moving the robot, and its connection dropped."""
OPEN_TIMEOUT_S = 3.0
"""s a connection has to finish its HTTP upgrade (a page's takes milliseconds)."""
SLOW_PAGE_BYTES = 256 * 1024
"""A page whose unsent data exceeds this misses ticks, status, events and the replies to its
own messages until it catches up (no backpressure on the control loop; a cmd_vel verdict it
missed is sent again with the next cmd_vel); one that stops answering pings is closed by the
library."""
GENERATED_TOKEN_BYTES = 18
MAX_WAITING = 8
"""Sockets waiting for their hello at once; one more closes the oldest of the peer (address)
with the most waiting. They do not count against ``max_pages``, so sockets that sit silent
cannot keep a page with the token (its E-STOP included) out: a real page says hello as soon
as its socket opens, and a peer opening sockets in a loop closes its own, not another
peer's page that is still saying hello. (Peers are told apart by address only: behind a
reverse proxy every socket is the proxy's, and a client with many addresses is many peers.)"""


@dataclass(eq=False)
class Page:
    """One open socket."""

    ws: ServerConnection
    gate: wire.FloodGate = field(default_factory=wire.FloodGate)
    admitted: bool = False  # counted against max_pages (from before its welcome is sent)
    ready: bool = False
    moving: bool = False
    cmd_vel_at: float | None = None
    """When its last accepted cmd_vel came, if its motion is a cmd_vel stream (None: a goal,
    or not moving): once the deadman has stopped that stream, a drop needs no stop of ours (it
    would stop another source's motion)."""
    motion: int = 0
    """The port's motion count after its last accepted cmd_vel or goal: a command from anyone
    since took the robot over, and a drop owes no stop (``commands.owes_stop``)."""
    last_cmd_verdict: tuple[bool, str | None] | None = None
    """The cmd_vel verdict the page shows, None when it shows something else (a goal's, an
    error): the next cmd_vel's verdict is then sent whatever it is."""


class Console:
    """The pages, as one output adapter of the daemon."""

    def __init__(self, ctx: FrontEndContext, token: str | None, max_pages: int,
                 files: dict[str, StaticFile]) -> None:
        self.ctx = ctx
        self.commands = ctx.commands
        self.token = token
        self.max_pages = max_pages
        self.files = files
        self.pages: set[Page] = set()
        self._waiting: dict[Page, None] = {}  # not yet welcomed, oldest first
        self.cap = wire.ConnectionCap()  # every TCP connection, before its upgrade too
        self._status: str | None = None
        self._limits: tuple[float | None, float | None] | None = None  # as the pages know them

    # ------------------------------------------------------------ outputs (loop, each tick)

    def on_tick(self, snap: Snapshot) -> None:
        if self.pages:
            self._drop_silent(asyncio.get_running_loop().time())
            self._broadcast(wire.tick_message(snap.odom, snap.wheels, snap.estop))
            limits = self.commands.live_params().limits
            now = (limits.linear.max_velocity, limits.angular.max_velocity)
            if now != self._limits:
                # The joystick's full scale follows a live change (it had kept the welcome's:
                # raised, full deflection still sent the old speed; lowered, the outer part of
                # its travel did nothing).
                if self._limits is not None:
                    self._broadcast(wire.limits_message(*now))
                self._limits = now

    def _drop_silent(self, now: float) -> None:
        for page in list(self.pages):
            ws = page.ws
            if isinstance(ws, MeteredConnection) and now - ws.last_heard > SILENT_PAGE_S:
                self._stop_if_moving(page, now)
                self.pages.discard(page)
                self.ctx.log.info("web console: page %s silent for %.1f s: dropped",
                                  _peer(ws), now - ws.last_heard)
                if ws.transport is not None:
                    ws.transport.abort()

    def _stop_if_moving(self, page: Page, now: float) -> None:
        """The stop a page that went away, or was hidden, owes the robot, once."""
        if page.moving and owes_stop(page.cmd_vel_at, now,
                                     self.commands.live_params().cmd_timeout,
                                     own=page.motion, latest=self.commands.motion_count):
            self.commands.stop(SOURCE)
        page.moving = False

    def on_status(self, status: dict[str, Any]) -> None:
        self._status = wire.encode({"type": "status", "status": status})
        self._broadcast(self._status)

    def on_event(self, event: dict[str, Any]) -> None:
        if self.pages:
            self._broadcast(wire.encode({"type": "event", "event": event}))

    def _broadcast(self, text: str) -> None:
        broadcast([page.ws for page in self.pages if page.ready and _keeps_up(page)], text)

    # ------------------------------------------------------------ HTTP

    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.partition("?")[0]
        if path == SOCKET_PATH:
            hosts = request.headers.get_all("Host")
            origins = request.headers.get_all("Origin")
            why = ("more than one Host or Origin header" if len(hosts) > 1 or len(origins) > 1
                   else check_request(next(iter(hosts), None), next(iter(origins), None),
                                      self.token is not None))
            if why is None:
                return None
            self.commands.reject(SOURCE, "web", why)
            return _response(403, "Forbidden", why.encode(), "text/plain; charset=utf-8")
        file = self.files.get(path)
        if file is None:
            return _response(404, "Not Found", b"not found\n", "text/plain; charset=utf-8")
        return _response(200, "OK", file.body, file.content_type)

    # ------------------------------------------------------------ one socket

    async def handle(self, ws: ServerConnection) -> None:
        page = Page(ws)
        if len(self._waiting) >= MAX_WAITING:
            oldest = _oldest_of_busiest_peer(self._waiting)
            self.commands.reject(SOURCE, "web", f"more than {MAX_WAITING} sockets without a "
                                 f"hello: the oldest of {_peer(oldest.ws)}'s closed")
            del self._waiting[oldest]
            if oldest.ws.transport is not None:
                oldest.ws.transport.abort()  # its handler's recv() ends with ConnectionClosed
        self._waiting[page] = None
        self.pages.add(page)
        loop = asyncio.get_running_loop()
        try:
            if not await self._hello(page):
                return
            async for raw in ws:
                if not page.gate.admit(loop.time()):
                    reason = f"flood: more than {page.gate.limit} messages in 1 s"
                    self.commands.reject(SOURCE, "web", reason)
                    self._stop_if_moving(page, loop.time())  # before a close that may wait
                    await ws.close(wire.CLOSE_POLICY, reason)
                    break
                self._dispatch(page, raw)
        except ConnectionClosed as exc:
            sent = exc.sent
            if sent is not None and sent.code == 1009:
                why = sent.reason  # the library's: a size, or too many fragments
                self.commands.reject(SOURCE, "web", (
                    f"{why}: socket closed" if "fragment" in why else
                    f"message larger than {wire.MAX_MESSAGE_BYTES} bytes: socket closed"))
            elif sent is not None and sent.code in (1002, 1007):
                # the library's own refusals: a protocol error, a text frame not UTF-8
                self.commands.reject(SOURCE, "web", f"{_short(sent.reason)} (close code "
                                     f"{sent.code}): socket closed")
        finally:
            if isinstance(ws, MeteredConnection) and ws.inflow.tripped:
                self.commands.reject(SOURCE, "web", f"flood: more than {ws.inflow.limit} bytes "
                                     "in 1 s (frames of any kind): socket closed")
            self._waiting.pop(page, None)
            self.pages.discard(page)
            self._stop_if_moving(page, loop.time())
            if page.ready:
                self.ctx.log.info("web console: page %s gone (%s)", _peer(ws),
                                  ws.close_reason or ws.close_code)

    async def _hello(self, page: Page) -> bool:
        ws = page.ws
        try:
            async with asyncio.timeout(wire.HELLO_TIMEOUT):
                raw = await ws.recv()
        except TimeoutError:
            why = f"no hello within {wire.HELLO_TIMEOUT:g} s"
            self.commands.reject(SOURCE, "web", f"{_peer(ws)}: {why}: socket closed")
            await ws.close(wire.CLOSE_POLICY, why)
            return False
        try:
            msg = wire.parse_message(raw)
        except wire.WireError as exc:
            self.commands.reject(SOURCE, "web", f"first message: {exc}")
            await ws.close(wire.CLOSE_POLICY, _short(f"first message: {exc}"))
            return False
        if not isinstance(msg, wire.Hello):
            self.commands.reject(SOURCE, "web", f"first message: a {msg.type}, not a hello: "
                                 "socket closed")
            await ws.close(wire.CLOSE_POLICY, "the first message must be a hello")
            return False
        if self.token is not None and not (
                msg.token is not None
                and hmac.compare_digest(msg.token.encode(), self.token.encode())):
            self.commands.reject(SOURCE, "web", "wrong or missing token")
            await ws.close(wire.CLOSE_TOKEN, "wrong or missing token")
            return False
        self._waiting.pop(page, None)
        if sum(p.admitted for p in self.pages) >= self.max_pages:
            why = f"too many pages open (at most {self.max_pages})"
            self.commands.reject(SOURCE, "web", f"{_peer(ws)}: {why}: socket closed")
            await ws.close(wire.CLOSE_BUSY, why)
            return False
        page.admitted = True  # before the first await: pages saying hello together count
        await ws.send(wire.welcome_message(self.ctx.settings.name, self.commands.live_config()
                                           ["config"], self.token is not None))
        if self._status is not None:
            await ws.send(self._status)
        page.ready = True
        self.ctx.log.info("web console: page connected from %s", _peer(ws))
        return True

    def _dispatch(self, page: Page, raw: str | bytes) -> None:
        try:
            msg = wire.parse_message(raw)
        except wire.WireError as exc:
            self.commands.reject(SOURCE, "web", str(exc))
            _reply(page, {"type": "error", "text": str(exc)})
            intended = wire.stop_intended(raw)
            if intended == "estop":
                self.commands.estop(SOURCE, f"E-STOP of the web console ({_peer(page.ws)}), "
                                    "whose message was refused")
                page.moving = False
            elif intended == "stop":
                self.commands.stop(SOURCE)
                page.moving = False
            return
        commands = self.commands
        if isinstance(msg, wire.CmdVel):
            verdict = commands.cmd_vel(SOURCE, msg.linear, msg.angular)
            if verdict.accepted:
                page.moving, page.motion = True, commands.motion_count
                page.cmd_vel_at = asyncio.get_running_loop().time()
            seen = (verdict.accepted, verdict.reason)
            # the stream is 10 Hz: changes only, and one a slow page missed is sent again
            if seen != page.last_cmd_verdict and _send(page, _verdict("cmd_vel", verdict)):
                page.last_cmd_verdict = seen
        elif isinstance(msg, wire.Goal):
            verdict = commands.goal(SOURCE, msg.x, msg.y, msg.theta)
            if verdict.accepted:  # a goal has no deadman: the stop on a drop stays owed
                page.moving, page.cmd_vel_at = True, None
                page.motion = commands.motion_count
            _reply(page, _verdict("goal", verdict))
        elif isinstance(msg, wire.Stop):
            if msg.owed:  # hidden: a button's stop cannot be told apart from it otherwise
                self._stop_if_moving(page, asyncio.get_running_loop().time())
            else:
                commands.stop(SOURCE)
                page.moving = False
        elif isinstance(msg, wire.Estop):
            commands.estop(SOURCE, msg.reason or "E-STOP button of the web console")
            page.moving = False
        elif isinstance(msg, wire.Release):
            # Every page shares the source `web`: the reason names which one released it.
            peer = _peer(page.ws)
            commands.release(SOURCE, f"{msg.reason} (page {peer})" if msg.reason
                             else f"page {peer}", presses=msg.presses)
        else:
            self.commands.reject(SOURCE, "web", "hello was already received")
            _reply(page, {"type": "error", "text": "hello was already received"})


class MeteredConnection(ServerConnection):
    """A socket whose bytes are counted as they arrive, before the library parses them:
    frames of any kind (pings, fragments, before the hello too) count, where the message
    gate sees whole messages only. Over the budget the connection is dropped at once: a ping
    flood without the token had held the loop at 95 % of a core (ticks late by 60 ms)."""

    def __init__(self, *args: Any, cap: wire.ConnectionCap, on_refused: Any,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.inflow = wire.ByteGate()
        self.last_heard = self.loop.time()  # loop time of the last byte from the page
        self._cap = cap
        self._on_refused = on_refused
        self._counted: str | None = None  # the peer the cap counts this connection for

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(transport)
        address = transport.get_extra_info("peername")
        peer = str(address[0]) if address else "?"
        why = self._cap.admit(peer)
        if why is not None:
            self._on_refused(why)
            transport.abort()
            return
        self._counted = peer

    def connection_lost(self, exc: Exception | None) -> None:
        if self._counted is not None:
            self._cap.closed(self._counted)
            self._counted = None
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        self.last_heard = self.loop.time()
        if self.inflow.tripped:
            return
        if not self.inflow.admit(len(data), asyncio.get_running_loop().time()):
            if self.transport is not None:
                self.transport.abort()  # no more parsing, no more pongs
            return
        super().data_received(data)


def _verdict(command: str, verdict: Any) -> dict[str, Any]:
    return {"type": "verdict", "command": command, "accepted": verdict.accepted,
            "reason": verdict.reason}


def _keeps_up(page: Page) -> bool:
    """Its unsent data is under SLOW_PAGE_BYTES (a page that does not read misses messages)."""
    transport = page.ws.transport
    return transport is not None and transport.get_write_buffer_size() < SLOW_PAGE_BYTES


def _send(page: Page, message: dict[str, Any]) -> bool:
    """A reply to this page alone (a verdict, an error), unless it is not keeping up; whether
    it went out."""
    if not _keeps_up(page):
        return False
    broadcast([page.ws], wire.encode(message))
    return True


def _reply(page: Page, message: dict[str, Any]) -> None:
    """A goal's verdict or an error: it takes the page's verdict line, so the next cmd_vel's
    verdict goes out whatever it is."""
    if _send(page, message):
        page.last_cmd_verdict = None


def _peer(ws: ServerConnection) -> str:
    address = ws.remote_address
    return str(address[0]) if address else "?"


def _oldest_of_busiest_peer(waiting: dict[Page, None]) -> Page:
    """The socket to close for a new one: the oldest of the peer with the most waiting
    (`waiting` is oldest first; among peers with as many, the one waiting longest)."""
    by_peer: dict[str, list[Page]] = {}
    for page in waiting:
        by_peer.setdefault(_peer(page.ws), []).append(page)
    return max(by_peer.values(), key=len)[0]


def _short(reason: str) -> str:
    """A close reason fits in 123 bytes of UTF-8."""
    data = reason.encode()
    return reason if len(data) <= 123 else data[:120].decode(errors="ignore") + "..."


def _library_log(log: logging.Logger) -> logging.Logger:
    """The library's own log without its per-request INFO lines (every GET, every close)."""
    child = log.getChild("web.websockets")
    child.setLevel(logging.WARNING)
    return child


def _response(status: int, phrase: str, body: bytes, content_type: str) -> Response:
    headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                       ("Connection", "close"), *SECURITY_HEADERS])
    return Response(status, phrase, headers, body)


async def run(ctx: FrontEndContext) -> None:
    """Serve the console until cancelled (a task of the daemon's TaskGroup)."""
    cfg = ctx.settings.web
    address = parse_listen(cfg.listen)
    configured = cfg.token.get_secret_value() if cfg.token is not None else None
    token, generated = access_token(configured, address,
                                    lambda: secrets.token_urlsafe(GENERATED_TOKEN_BYTES))
    console = Console(ctx, token, cfg.max_pages, load_files())
    connection = partial(MeteredConnection, cap=console.cap,
                         on_refused=partial(ctx.commands.reject, SOURCE, "web"))
    try:
        server = await serve(
            console.handle, address.host, address.port,
            process_request=console.process_request,
            max_size=wire.MAX_MESSAGE_BYTES, max_queue=16, compression=None,
            create_connection=connection,  # type: ignore[arg-type]
            ping_interval=PING_INTERVAL_S, ping_timeout=PING_TIMEOUT_S, close_timeout=1.0,
            open_timeout=OPEN_TIMEOUT_S,
            # The library's writes wait for the page to drain past this: at SLOW_PAGE_BYTES
            # the console stops writing to it first.
            write_limit=SLOW_PAGE_BYTES,
            server_header=None,
            logger=_library_log(ctx.log),
        )
    except OSError as exc:
        raise FrontEndError(f"web console: cannot listen on {cfg.listen}: "
                            f"{exc.strerror or exc}") from None
    ctx.add_output(console)
    if generated:
        ctx.log.warning("web console: no [web] token configured: generated one for this run; "
                        "open %s", address.url(token))
    else:
        ctx.log.info("web console on %s%s", address.url(),
                     " (token required)" if token is not None else "")
    try:
        await server.serve_forever()
    finally:
        ctx.remove_output(console)
        server.close(reason="robotd is stopping")
        await server.wait_closed()
