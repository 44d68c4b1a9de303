"""The console's socket with plain ``websockets`` clients: commands, token, bad input, floods.

The server is the real :func:`robotd.web.server.run` on its own loop; the daemon's command port
is a recorder (``fakes.FakePort``), so what would have reached the motors is visible exactly.
"""

from __future__ import annotations

import contextlib
import json
import socket
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from robotd.web import protocol as wire
from robotd.web import server
from robotd.web.static import SOCKET_PATH

from .fakes import Served, make_settings, serve_console, wait_for

TOKEN = "test-token-0123456789"


@pytest.fixture
def console() -> Iterator[Served]:
    with serve_console(make_settings(TOKEN)) as served:
        yield served


_open: list[ClientConnection] = []


@pytest.fixture(autouse=True)
def _close_clients() -> Iterator[None]:
    yield
    while _open:
        _open.pop().close()


def open_socket(served: Served, **kw: Any) -> ClientConnection:
    with contextlib.ExitStack() as stack:  # closed by _close_clients, not here
        ws = stack.enter_context(connect(served.ws_url, open_timeout=5, **kw))
        stack.pop_all()
    _open.append(ws)
    return ws


def hello(served: Served, token: str | None = TOKEN, **kw: Any) -> ClientConnection:
    ws = open_socket(served, **kw)
    ws.send(json.dumps({"type": "hello", "token": token}))
    return ws


def welcomed(served: Served) -> ClientConnection:
    ws = hello(served)
    assert json.loads(ws.recv(5))["type"] == "welcome"
    return ws


def closed_with(ws: ClientConnection) -> tuple[int, str]:
    """Read until the server closes; its close code and reason."""
    with pytest.raises(ConnectionClosed) as info:
        while True:
            ws.recv(5)
    rcvd = info.value.rcvd
    assert rcvd is not None, "the connection dropped without a close frame"
    return rcvd.code, rcvd.reason


def next_of(ws: ClientConnection, kind: str) -> dict[str, Any]:
    for _ in range(200):
        msg = json.loads(ws.recv(5))
        if msg["type"] == kind:
            return msg
    raise AssertionError(f"no {kind} message")


def test_page_files_are_served_with_a_strict_policy(console: Served) -> None:
    with urllib.request.urlopen(console.url, timeout=5) as r:
        body = r.read().decode()
        headers = r.headers
    assert 'aria-label="joystick"' in body and 'aria-label="map"' in body
    assert "http://" not in body and "https://" not in body  # nothing fetched from elsewhere
    assert "default-src 'self'" in headers["Content-Security-Policy"]
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    assert headers["Content-Type"].startswith("text/html")
    with urllib.request.urlopen(console.url + "app.js", timeout=5) as r:
        assert r.headers["Content-Type"].startswith("text/javascript")
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(console.url + "../etc/passwd", timeout=5)
    assert info.value.code == 404


def test_commands_reach_the_port_as_source_web(console: Served) -> None:
    ws = welcomed(console)
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": -1}))
    ws.send(json.dumps({"type": "goal", "x": 1.0, "y": 2.0, "theta": None}))
    assert next_of(ws, "verdict") == {"type": "verdict", "command": "cmd_vel",
                                      "accepted": True, "reason": None}
    assert next_of(ws, "verdict") == {"type": "verdict", "command": "goal", "accepted": True,
                                      "reason": None}
    ws.send(json.dumps({"type": "estop"}))
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": 0.0}))
    refused = next_of(ws, "verdict")
    assert refused["command"] == "cmd_vel" and refused["reason"] == "e-stop latched"
    tick = next_of(ws, "tick")
    assert tick["estop"]["latched"] is True and tick["estop"]["source"] == "web"
    ws.send(json.dumps({"type": "release"}))
    ws.send(json.dumps({"type": "stop"}))
    ws.close()
    wait_for(lambda: console.port.calls[-1] == ("stop", "web"))
    calls = console.port.calls
    assert calls[:3] == [("cmd_vel", "web", 0.2, -1), ("goal", "web", 1.0, 2.0, None),
                         ("estop", "web", "E-STOP button of the web console")]
    assert ("release", "web", "page 127.0.0.1") in calls


def test_a_hidden_pages_owed_stop_spares_a_robot_someone_else_took_over(
        console: Served) -> None:
    """A page's goal ran, robotctl then sent one of its own, and the phone's screen locked:
    the page's stop on being hidden ended robotctl's goal. It is sent as owed now, and kept
    only while the page's motion is the robot's; a button's stop always acts."""
    port = console.port
    ws = welcomed(console)
    ws.send(json.dumps({"type": "goal", "x": 1.0, "y": 0.0, "theta": None}))
    assert next_of(ws, "verdict")["accepted"] is True
    ws.send(json.dumps({"type": "stop", "owed": True}))  # its own goal runs: stopped
    wait_for(lambda: port.calls[-1] == ("stop", "web"))
    ws.send(json.dumps({"type": "goal", "x": 2.0, "y": 0.0, "theta": None}))
    assert next_of(ws, "verdict")["accepted"] is True
    port.goal("bus", 3.0, 0.0, None)  # robotctl takes the robot over
    ws.send(json.dumps({"type": "stop", "owed": True}))
    ws.send(json.dumps({"type": "nonsense"}))  # answered after the stop was handled
    next_of(ws, "error")
    assert [c for c in port.calls if c[0] != "reject"][-1] == ("goal", "bus", 3.0, 0.0, None)
    ws.send(json.dumps({"type": "stop", "owed": "yes"}))  # malformed: a stop all the same
    assert "owed" in next_of(ws, "error")["text"]
    wait_for(lambda: ("stop", "web") in port.calls[-2:])
    n = len(port.calls)
    ws.send(json.dumps({"type": "stop"}))  # a button: whatever runs is stopped
    wait_for(lambda: ("stop", "web") in port.calls[n:])


def test_a_page_that_drops_while_driving_stops_the_robot(console: Served) -> None:
    ws = welcomed(console)
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.3, "angular": 0.0}))
    next_of(ws, "tick")
    ws.socket.shutdown(socket.SHUT_RDWR)  # no close frame: the network went away
    ws.close()
    wait_for(lambda: console.port.calls[-1] == ("stop", "web"))


@pytest.mark.parametrize("token", [None, "", "wrong-token-0123456789", TOKEN + "x"])
def test_a_wrong_or_missing_token_is_refused(console: Served, token: str | None) -> None:
    ws = hello(console, token)
    with contextlib.suppress(ConnectionClosed):  # the refusal may come first
        ws.send(json.dumps({"type": "cmd_vel", "linear": 0.5, "angular": 0.0}))
    assert closed_with(ws) == (wire.CLOSE_TOKEN, "wrong or missing token")
    assert console.port.motion() == []
    assert ("reject", "web", "web", "wrong or missing token") in console.port.calls


def test_the_first_message_must_be_a_hello(console: Served) -> None:
    ws = open_socket(console)
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.5, "angular": 0.0}))
    code, reason = closed_with(ws)
    assert code == wire.CLOSE_POLICY and "hello" in reason
    assert console.port.motion() == []


def test_a_silent_socket_is_closed(monkeypatch: pytest.MonkeyPatch, console: Served) -> None:
    monkeypatch.setattr(wire, "HELLO_TIMEOUT", 0.3)
    ws = open_socket(console)
    assert closed_with(ws) == (wire.CLOSE_POLICY, "no hello within 0.3 s")


BAD = [
    ("not json", "not JSON"),
    ("[" * 4000, "JSON nested too deeply"),  # a RecursionError in json, not a ValueError
    ("[1, 2]", "expected a JSON object"),
    ('"cmd_vel"', "expected a JSON object"),
    ('{"type": "warp", "speed": 9}', "type: expected one of"),
    ('{"linear": 1, "angular": 0}', "type: expected one of"),
    ('{"type": "cmd_vel", "linear": "0.5", "angular": 0}', "linear"),
    ('{"type": "cmd_vel", "linear": true, "angular": 0}', "linear"),
    ('{"type": "cmd_vel", "linear": NaN, "angular": 0}', "NaN is not a finite number"),
    ('{"type": "cmd_vel", "linear": 1e999, "angular": 0}', "linear"),
    ('{"type": "cmd_vel", "linear": 0.1}', "angular: Field required"),
    ('{"type": "cmd_vel", "linear": 0.1, "angular": 0, "turbo": 1}', "turbo: unknown key"),
    ('{"type": "goal", "x": 1, "y": [2]}', "y"),
    ('{"type": "estop", "reason": "' + "x" * 300 + '"}', "reason"),
    ('{"type": "hello", "token": "again"}', "hello was already received"),
]


def test_malformed_messages_are_refused_and_the_socket_stays(console: Served) -> None:
    ws = welcomed(console)
    for raw, expected in BAD:
        ws.send(raw)
        error = next_of(ws, "error")
        assert expected in error["text"], (raw, error)
    ws.send(b"\x00binary")
    assert "binary frames" in next_of(ws, "error")["text"]
    assert console.port.motion() == []
    # every one refused, counted (the second hello too) and the binary frame besides
    assert sum(c[0] == "reject" for c in console.port.calls) == len(BAD) + 1
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.1, "angular": 0.0}))
    wait_for(lambda: console.port.motion() == [("cmd_vel", "web", 0.1, 0.0)])
    ws.close()


def test_an_oversized_message_closes_that_socket_only(console: Served) -> None:
    other = welcomed(console)
    ws = welcomed(console)
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.1, "angular": 0.0,
                        "pad": "x" * wire.MAX_MESSAGE_BYTES}))
    code, _ = closed_with(ws)
    assert code == 1009
    assert console.port.motion() == []
    other.send(json.dumps({"type": "cmd_vel", "linear": 0.1, "angular": 0.0}))
    wait_for(lambda: console.port.motion() == [("cmd_vel", "web", 0.1, 0.0)])
    other.close()


def test_a_flood_disconnects_that_page_and_spares_the_others(console: Served) -> None:
    calm = welcomed(console)
    flood = welcomed(console)
    message = json.dumps({"type": "cmd_vel", "linear": 0.01, "angular": 0.0})
    sent = 0
    with pytest.raises(ConnectionClosed) as info:
        for _ in range(5000):  # bounded: the server closes long before
            flood.send(message)
            sent += 1
    rcvd = info.value.rcvd
    # Cut by the message gate (a close frame saying why), or by the byte gate when one read
    # of the burst held more than its budget (the connection dropped): a flood either way.
    if rcvd is not None:
        assert rcvd.code == wire.CLOSE_POLICY
        assert rcvd.reason == (f"flood: more than {wire.FLOOD_MESSAGES_PER_SECOND} messages "
                               "in 1 s")
    else:
        wait_for(lambda: any(c[0] == "reject" and "flood" in str(c) for c in
                             console.port.calls))
    floods = [c for c in console.port.motion() if c[2] == 0.01]
    assert len(floods) <= wire.FLOOD_MESSAGES_PER_SECOND < sent
    calm.send(json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": 0.0}))
    # (the flood may have been cut before any of its messages was taken: none before it)
    wait_for(lambda: console.port.motion()[-1:] == [("cmd_vel", "web", 0.2, 0.0)])
    assert next_of(calm, "tick")["type"] == "tick"
    calm.close()


def test_a_ping_flood_before_the_hello_is_cut_by_its_bytes(console: Served) -> None:
    """Pings never reach the message gate and need no token: ~220,000 a second had held the
    daemon's loop at 95 % of a core (ticks late by 60 ms), and a flood of fragments too."""
    calm = welcomed(console)
    flood = open_socket(console)
    sent = 0
    with pytest.raises(ConnectionClosed):
        for _ in range(200_000):  # bounded: cut after ~5,500 empty pings (6 bytes each)
            flood.ping()
            sent += 1
    assert sent * 6 <= 4 * wire.FLOOD_BYTES_PER_SECOND
    wait_for(lambda: any(c[0] == "reject" and "more than 32768 bytes in 1 s" in str(c)
                         for c in console.port.calls))
    calm.send(json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": 0.0}))
    wait_for(lambda: console.port.motion()[-1:] == [("cmd_vel", "web", 0.2, 0.0)])
    calm.close()


def test_the_byte_gate_counts_a_sliding_window_of_any_frames() -> None:
    gate = wire.ByteGate(limit=100, window=1.0)
    assert gate.admit(60, 0.0) and gate.admit(40, 0.5)  # 100: at the limit
    assert gate.admit(50, 1.5)  # half of the window before still inside: 50 + 50
    assert not gate.admit(1, 1.5) and gate.tripped
    assert not gate.admit(1, 9.0)  # for good
    edge = wire.ByteGate(limit=100)  # fixed windows let twice the budget across a boundary
    assert edge.admit(10, 0.0) and edge.admit(90, 0.99)
    assert not edge.admit(90, 1.0)
    quiet = wire.ByteGate(limit=100)  # a quiet window between: the past no longer counts
    assert quiet.admit(100, 0.0) and quiet.admit(100, 2.0)


def test_a_verdict_line_never_shows_another_commands_verdict(console: Served) -> None:
    """The cmd_vel verdict was sent on change only, though a goal's verdict or an error had
    taken its place on the page: a refused cmd_vel stream left "goal accepted" showing."""
    ws = welcomed(console)
    cmd = json.dumps({"type": "cmd_vel", "linear": 0.1, "angular": 0.0})
    ws.send(cmd)
    assert next_of(ws, "verdict")["command"] == "cmd_vel"  # the first one, always
    ws.send(json.dumps({"type": "goal", "x": 1.0, "y": 0.0}))
    assert next_of(ws, "verdict")["command"] == "goal"
    ws.send(cmd)  # the same verdict as before the goal's: sent again
    assert next_of(ws, "verdict")["command"] == "cmd_vel"
    ws.send(json.dumps({"type": "hello", "token": TOKEN}))
    assert next_of(ws, "error")["text"] == "hello was already received"
    assert any(c[0] == "reject" and "hello was already received" in str(c)
               for c in console.port.calls)
    ws.send(cmd)
    assert next_of(ws, "verdict")["command"] == "cmd_vel"
    ws.close()


def test_pages_beyond_the_cap_are_turned_away() -> None:
    with serve_console(make_settings(TOKEN, max_pages=2)) as served:
        pages = [welcomed(served), welcomed(served)]
        extra = hello(served)  # turned away once it said who it is, not before
        assert closed_with(extra) == (wire.CLOSE_BUSY, "too many pages open (at most 2)")
        next_of(pages[0], "tick")
        pages[1].close()
        welcomed(served).close()  # a freed place is taken again
        pages[0].close()


def test_sockets_that_never_say_hello_cannot_keep_a_page_with_the_token_out() -> None:
    with serve_console(make_settings(TOKEN, max_pages=2)) as served:
        silent = [open_socket(served) for _ in range(server.MAX_WAITING + 4)]
        page = welcomed(served)  # the operator's page still gets in, E-STOP and all
        page.send(json.dumps({"type": "estop"}))
        wait_for(lambda: any(c[0] == "estop" for c in served.port.calls))
        closed = 0
        for ws in silent[:4]:  # the oldest were closed to make room
            with pytest.raises(ConnectionClosed):
                ws.recv(5)
            closed += 1
        rejected = [c for c in served.port.calls if c[0] == "reject"]
        assert closed == 4 and sum("without a hello" in c[3] for c in rejected) >= 4
        page.close()


def _socket_from(served: Served, source: str) -> ClientConnection:
    """A socket from another loopback address: another peer, as another machine would be."""
    raw = socket.create_connection(("127.0.0.1", served.http_port), timeout=5,
                                   source_address=(source, 0))
    return open_socket(served, sock=raw)


def test_a_peer_opening_sockets_in_a_loop_closes_its_own_not_anothers_page() -> None:
    with serve_console(make_settings(TOKEN, max_pages=2)) as served:
        flood = [_socket_from(served, "127.0.0.2") for _ in range(server.MAX_WAITING)]
        page = open_socket(served)  # the operator's page, its hello not sent yet
        flood += [_socket_from(served, "127.0.0.2") for _ in range(2 * server.MAX_WAITING)]
        page.send(json.dumps({"type": "hello", "token": TOKEN}))
        assert json.loads(page.recv(5))["type"] == "welcome"  # before: closed as the oldest
        for ws in flood[:2 * server.MAX_WAITING]:  # the flooding peer's oldest made the room
            with pytest.raises(ConnectionClosed):
                ws.recv(5)
        rejected = [c[3] for c in served.port.calls if c[0] == "reject"]
        assert sum("the oldest of 127.0.0.2's closed" in r for r in rejected) >= 16, rejected
        page.close()


def test_another_sites_script_cannot_open_the_socket(console: Served) -> None:
    with pytest.raises(InvalidStatus) as info:
        open_socket(console, origin="http://evil.example")
    assert info.value.response.status_code == 403
    assert b"not this console's page" in info.value.response.body
    page_origin = f"http://127.0.0.1:{console.http_port}"
    welcomed_ws = hello(console, origin=page_origin)
    assert json.loads(welcomed_ws.recv(5))["type"] == "welcome"
    welcomed_ws.close()


def test_without_a_token_only_loopback_host_names_are_served() -> None:
    with serve_console(make_settings(None)) as served:
        ws = hello(served, None)
        assert json.loads(ws.recv(5))["type"] == "welcome"
        ws.close()
        # a name rebound to 127.0.0.1 by some web site: refused
        assert upgrade_status(served, "rebound.example") == 403
        assert upgrade_status(served, f"localhost:{served.http_port}") == 101
        with pytest.raises(InvalidStatus) as info:  # two Host headers
            open_socket(served, additional_headers={"Host": "localhost"})
        assert info.value.response.status_code == 403
        assert served.port.motion() == []


def upgrade_status(served: Served, host: str) -> int:
    """The status of a WebSocket upgrade request naming ``host`` (sent by hand)."""
    request = (f"GET /ws HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
               "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
               "Sec-WebSocket-Version: 13\r\n\r\n")
    with socket.create_connection(("127.0.0.1", served.http_port), timeout=5) as s:
        s.sendall(request.encode())
        return int(s.recv(1024).split()[1])


def test_a_port_in_use_is_a_clear_start_error() -> None:
    import asyncio
    import logging

    from robotd.frontends import FrontEndContext, FrontEndError
    from robotd.web import server

    from .fakes import FakePort

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        settings = make_settings(TOKEN, listen=f"127.0.0.1:{port}")

        async def start() -> None:
            ctx = FrontEndContext(settings=settings, commands=FakePort(settings),  # type: ignore[arg-type]
                                  add_output=lambda a: None, remove_output=lambda a: None,
                                  status=dict, loop=asyncio.get_running_loop(),
                                  log=logging.getLogger("test"))
            await server.run(ctx)

        with pytest.raises(FrontEndError, match=f"cannot listen on 127.0.0.1:{port}"):
            asyncio.run(start())


def _masked_text_frame(text: str) -> bytes:
    """One masked text frame, as a browser sends it (a client must mask; RFC 6455 5.3)."""
    data = text.encode()
    assert len(data) < 126
    mask = b"\x01\x02\x03\x04"
    return bytes([0x81, 0x80 | len(data)]) + mask + bytes(b ^ mask[i % 4]
                                                         for i, b in enumerate(data))


def test_a_page_that_vanishes_mid_goal_is_stopped_once_it_misses_its_pings(
        console: Served) -> None:
    """A phone that goes out of range leaves a half-open connection: nothing closes it, and a
    goal has no deadman. The server's pings find it gone within a few seconds and stop it."""
    with socket.create_connection(("127.0.0.1", console.http_port), timeout=5) as raw:
        raw.sendall(f"GET {SOCKET_PATH} HTTP/1.1\r\nHost: 127.0.0.1:{console.http_port}\r\n"
                    "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                    "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                    "Sec-WebSocket-Version: 13\r\n\r\n".encode())
        assert raw.recv(4096).startswith(b"HTTP/1.1 101")
        raw.sendall(_masked_text_frame(json.dumps({"type": "hello", "token": TOKEN})))
        raw.sendall(_masked_text_frame(json.dumps({"type": "goal", "x": 3.0, "y": 0.0})))
        wait_for(lambda: ("goal", "web", 3.0, 0.0, None) in console.port.calls)
        # from here the page reads nothing and answers no ping, its socket left open
        wait_for(lambda: console.port.calls[-1] == ("stop", "web"),
                 timeout=3 * (server.PING_INTERVAL_S + server.PING_TIMEOUT_S))


class _Transport:
    def __init__(self, unsent: int) -> None:
        self.unsent = unsent

    def get_write_buffer_size(self) -> int:
        return self.unsent


class _Connection:
    def __init__(self, unsent: int) -> None:
        self.transport = _Transport(unsent)


def test_a_page_that_does_not_read_gets_no_replies_either(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """Its verdicts and errors are skipped like its ticks: a page sending bad messages and
    reading none cannot grow the daemon's buffers with the replies."""
    sent: list[tuple[list[Any], str]] = []
    monkeypatch.setattr(server, "broadcast", lambda targets, text: sent.append((targets, text)))
    slow = server.Page(_Connection(server.SLOW_PAGE_BYTES))  # type: ignore[arg-type]
    keeping_up = server.Page(_Connection(server.SLOW_PAGE_BYTES - 1))  # type: ignore[arg-type]
    server._send(slow, {"type": "error", "text": "x"})
    assert sent == []
    server._send(keeping_up, {"type": "error", "text": "x"})
    assert [targets for targets, _text in sent] == [[keeping_up.ws]]


def test_a_cmd_vel_verdict_a_slow_page_missed_is_sent_once_it_keeps_up(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from robotd.inbox import Verdict

    sent: list[str] = []
    monkeypatch.setattr(server, "broadcast", lambda targets, text: sent.append(text))
    refused = Verdict(False, "e-stop latched by zenoh: release it first")

    class Port:
        def cmd_vel(self, source: str, linear: float, angular: float) -> Verdict:
            return refused

    console = server.Console.__new__(server.Console)
    console.commands = Port()  # type: ignore[assignment]
    page = server.Page(_Connection(server.SLOW_PAGE_BYTES))  # type: ignore[arg-type]
    message = json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": 0.0})
    console._dispatch(page, message)  # refused while the page is behind: not sent
    assert sent == []
    page.ws.transport.unsent = 0  # caught up
    console._dispatch(page, message)  # the same refusal: sent now, not taken as told
    assert [json.loads(t)["accepted"] for t in sent] == [False]
    console._dispatch(page, message)  # and then only changes, as before
    assert len(sent) == 1


def _upgrade(port: int) -> socket.socket:
    """A raw socket past its HTTP upgrade: it answers no ping and reads nothing more."""
    raw = socket.create_connection(("127.0.0.1", port), timeout=5)
    raw.sendall(f"GET {SOCKET_PATH} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    assert raw.recv(4096).startswith(b"HTTP/1.1 101")
    return raw


def test_a_silent_page_is_stopped_by_the_consoles_own_bound(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The library's keepalive waits, unbounded, for a page's unsent data to drain before its
    ping: a page that vanished while behind was never closed, its goal ran on. The console
    bounds it itself, from the bytes that arrive (here with the library's pings off)."""
    monkeypatch.setattr(server, "PING_INTERVAL_S", 3600.0)
    with serve_console(make_settings(TOKEN)) as console, _upgrade(console.http_port) as raw:
        raw.sendall(_masked_text_frame(json.dumps({"type": "hello", "token": TOKEN})))
        raw.sendall(_masked_text_frame(json.dumps({"type": "goal", "x": 3.0, "y": 0.0})))
        wait_for(lambda: ("goal", "web", 3.0, 0.0, None) in console.port.calls)
        wait_for(lambda: console.port.calls[-1] == ("stop", "web"),
                 timeout=3 * server.SILENT_PAGE_S)
        assert console.call(lambda: len(console.outputs[0].pages)) == 0


def test_connections_are_capped_per_peer_before_their_upgrade(console: Served) -> None:
    """Sockets that never finish their upgrade need no token: 250 of them had taken the
    daemon's file descriptors, a real page could not connect and the log could not open."""
    held = [socket.create_connection(("127.0.0.1", console.http_port), timeout=5)
            for _ in range(wire.MAX_CONNECTIONS_PER_PEER)]
    try:
        wait_for(lambda: console.call(lambda: sum(
            console.outputs[0].cap.open.values())) == wire.MAX_CONNECTIONS_PER_PEER)
        with socket.create_connection(("127.0.0.1", console.http_port), timeout=5) as extra:
            assert extra.recv(1) == b""  # dropped at once
        wait_for(lambda: any(c[0] == "reject" and "more than 16 connections open from "
                             "127.0.0.1" in c[3] for c in console.port.calls))
    finally:
        for s in held:
            s.close()
    wait_for(lambda: console.call(lambda: sum(console.outputs[0].cap.open.values())) == 0)
    welcomed(console)  # room again


@pytest.mark.parametrize("message", [
    {"type": "estop", "reason": "x" * 500},
    {"type": "estop", "reason": 42},
    {"type": "estop", "source": "bumper"},
])
def test_an_estop_latches_whatever_else_is_wrong_with_it(console: Served,
                                                         message: dict[str, Any]) -> None:
    """A bumper script whose E-STOP carried one field too many got an error, and no latch."""
    ws = welcomed(console)
    ws.send(json.dumps(message))
    assert next_of(ws, "error")["type"] == "error"
    wait_for(lambda: console.port.estop_state.latched)
    assert console.port.calls[-1][0] == "estop"


def test_a_stop_with_an_extra_key_stops(console: Served) -> None:
    ws = welcomed(console)
    ws.send(json.dumps({"type": "cmd_vel", "linear": 0.2, "angular": 0.0}))
    wait_for(lambda: console.port.motion())
    ws.send(json.dumps({"type": "stop", "now": True}))
    assert "now: unknown key" in next_of(ws, "error")["text"]
    wait_for(lambda: console.port.calls[-1] == ("stop", "web"))


def test_a_key_given_twice_is_refused(console: Served) -> None:
    """json took the last one: {"type": "stop", "type": "cmd_vel"} drove the robot."""
    ws = welcomed(console)
    ws.send('{"type": "stop", "type": "cmd_vel", "linear": 0.05, "angular": 0}')
    assert next_of(ws, "error")["text"] == "key type given twice"
    wait_for(lambda: console.port.calls[-1] == ("stop", "web"))  # one of its types: a stop
    assert console.port.motion() == []


def test_a_key_with_a_newline_cannot_forge_a_log_line() -> None:
    forged = "x\n2026-12-24 12:00:00 WARNING event estop: e-stop released (FORGED)"
    with pytest.raises(wire.WireError) as refused:
        wire.parse_message(json.dumps({"type": "stop", forged: 1}))
    assert "\n" not in str(refused.value) and len(str(refused.value)) < 80


def test_refusals_before_the_welcome_and_bad_utf8_are_counted(
        console: Served, monkeypatch: pytest.MonkeyPatch) -> None:
    ws = hello(console)  # a hello, then a text frame that is not UTF-8
    assert json.loads(ws.recv(5))["type"] == "welcome"
    with _upgrade(console.http_port) as raw:
        raw.sendall(_masked_text_frame(json.dumps({"type": "hello", "token": TOKEN})))
        raw.sendall(_masked_bytes_frame(b'{"type": "stop", "x": "\xff"}'))
        wait_for(lambda: any(c[0] == "reject" and "close code 1007" in c[3]
                             for c in console.port.calls))
    not_hello = open_socket(console)
    not_hello.send(json.dumps({"type": "stop"}))
    assert closed_with(not_hello)[0] == wire.CLOSE_POLICY
    wait_for(lambda: any(c[0] == "reject" and "a stop, not a hello" in c[3]
                         for c in console.port.calls))
    monkeypatch.setattr(wire, "HELLO_TIMEOUT", 0.2)
    silent = open_socket(console)
    assert closed_with(silent) == (wire.CLOSE_POLICY, "no hello within 0.2 s")
    wait_for(lambda: any(c[0] == "reject" and "no hello within 0.2 s" in c[3]
                         for c in console.port.calls))


def _masked_bytes_frame(data: bytes) -> bytes:
    """One masked text frame of any bytes (a browser would never send this: not UTF-8)."""
    assert len(data) < 126
    mask = b"\x01\x02\x03\x04"
    return bytes([0x81, 0x80 | len(data)]) + mask + bytes(b ^ mask[i % 4]
                                                         for i, b in enumerate(data))


def test_a_dropped_page_whose_stream_the_deadman_ended_owes_no_stop() -> None:
    """A page that drove with cmd_vel and went quiet: the deadman stopped it; a stop on its
    close came later and ended whatever another source was doing then."""
    from .fakes import FakePort

    port = FakePort(make_settings(TOKEN))
    ctx = type("Ctx", (), {"commands": port, "log": None})()
    console = server.Console(ctx, TOKEN, 4, {})  # type: ignore[arg-type]
    page = server.Page(ws=None)  # type: ignore[arg-type]
    timeout = port.settings.controller.cmd_timeout
    page.moving, page.cmd_vel_at = True, 10.0
    console._stop_if_moving(page, 10.0 + timeout + 0.01)
    assert port.calls == [] and not page.moving
    page.moving, page.cmd_vel_at = True, 10.0
    console._stop_if_moving(page, 10.0 + timeout / 2)  # still driving: stopped
    assert port.calls == [("stop", "web")]
    page.moving, page.cmd_vel_at = True, None  # a goal: no deadman, always stopped
    console._stop_if_moving(page, 1e6)
    assert port.calls == [("stop", "web")] * 2
    # ... unless someone has commanded since (another page, robotctl): the robot is theirs
    page.moving, page.motion = True, port.motion_count
    port.goal("web", 1.0, 0.0, None)
    console._stop_if_moving(page, 1e6)
    assert port.calls[-1][0] == "goal" and not page.moving
