"""Listen addresses, access rules and the ``[web]`` settings (pure functions)."""

from __future__ import annotations

import pytest

from robotd.config import ConfigError, load_settings
from robotd.listen import ListenAddress, parse_listen
from robotd.web.address import access_token, check_request
from robotd.web.protocol import FloodGate


@pytest.mark.parametrize(("text", "host", "port", "loopback"), [
    ("8080", "127.0.0.1", 8080, True),
    ("127.0.0.1:9000", "127.0.0.1", 9000, True),
    ("0.0.0.0:80", "0.0.0.0", 80, False),
    ("[::1]:8080", "::1", 8080, True),
    ("[::]:8080", "::", 8080, False),
    ("localhost:1", "localhost", 1, True),
    ("robot-1.lan:8080", "robot-1.lan", 8080, False),
])
def test_listen_addresses(text: str, host: str, port: int, loopback: bool) -> None:
    address = parse_listen(text)
    assert (address.host, address.port, address.loopback) == (host, port, loopback)


@pytest.mark.parametrize(("text", "why"), [
    ("", "empty address"),
    ("host:", "port must be a number"),
    ("127.0.0.1:0", "port must be a number 1-65535"),
    ("127.0.0.1:65536", "port must be a number 1-65535"),
    (":8080", "empty host"),
    ("::1:8080", "in brackets"),
    ("[::1:8080", "unclosed"),
    ("bad_host!:80", "neither an IP address nor a host name"),
    ("8080x", "port must be a number"),
])
def test_bad_listen_addresses(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_listen(text)


def test_a_token_is_generated_beyond_loopback_only() -> None:
    def gen() -> str:
        return "generated-token"

    assert access_token(None, ListenAddress("127.0.0.1", 1), gen) == (None, False)
    assert access_token(None, ListenAddress("0.0.0.0", 1), gen) == ("generated-token", True)
    assert access_token("mine", ListenAddress("0.0.0.0", 1), gen) == ("mine", False)
    assert access_token("mine", ListenAddress("::1", 1), gen) == ("mine", False)
    assert ListenAddress("0.0.0.0", 8080).url("t") == "http://<this-machine's-address>:8080/#token=t"


@pytest.mark.parametrize(("host", "origin", "token", "refused"), [
    ("127.0.0.1:8080", "http://127.0.0.1:8080", False, None),
    ("localhost:8080", None, False, None),
    ("[::1]:8080", "http://[::1]:8080", False, None),
    ("robot.lan:8080", "http://robot.lan:8080", False, "not a loopback name"),
    ("robot.lan:8080", "http://robot.lan:8080", True, None),
    ("robot.lan", "https://robot.lan", True, None),
    ("127.0.0.1:8080", "http://evil.example", False, "is not this console's page"),
    ("robot.lan:8080", "http://evil.example", True, "is not this console's page"),
    ("127.0.0.1:8080", "null", False, "is not this console's page"),
    (None, None, True, "no Host header"),
])
def test_handshake_rules(host: str | None, origin: str | None, token: bool,
                         refused: str | None) -> None:
    why = check_request(host, origin, token)
    assert (why is None) if refused is None else (why is not None and refused in why)


def test_flood_gate_trips_above_the_rate() -> None:
    gate = FloodGate(limit=10, window=1.0)
    assert all(gate.admit(t * 0.1) for t in range(40))  # 10 a second for 4 s: fine
    assert all(gate.admit(6.0 + i * 0.001) for i in range(10))  # a burst of 10: fine
    assert not gate.admit(6.01)  # the 11th within 1 s


def test_web_settings_and_flag() -> None:
    web = load_settings(None, {("web", "listen"): "9000", ("web", "enabled"): True}).web
    assert web.enabled and web.listen == "9000" and web.token is None
    assert not load_settings(None, {}).web.enabled
    with pytest.raises(ConfigError, match=r"web.listen: .*port must be a number.*\(from --web\)"):
        load_settings(None, {("web", "listen"): "host:x"})
    with pytest.raises(ConfigError, match=r"web\.token: String should have at least 16"):
        load_settings(None, {("web", "token"): "short"})
    with pytest.raises(ConfigError, match=r"web\.max_pages"):
        load_settings(None, {("web", "max_pages"): 0})
