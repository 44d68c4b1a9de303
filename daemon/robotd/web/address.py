"""Where the console listens and who may use it (pure: text in, values out).

Rules: a page from beyond loopback needs the token; a configured token is required on loopback
too. Without a token (loopback only) the ``Host`` header must name a loopback host, so that a
web site the user visits cannot reach the robot by rebinding its own name to 127.0.0.1; and a
browser's ``Origin`` must always be the page's own host, so that another site's script cannot
open the socket (browsers send ``Origin`` on every WebSocket, a script cannot forge it).
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain"})
_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"{_LABEL}(?:\.{_LABEL})*")


@dataclass(frozen=True, slots=True)
class ListenAddress:
    host: str
    port: int

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def url(self, token: str | None = None) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        if host in ("0.0.0.0", "[::]"):
            host = "<this-machine's-address>"
        return f"http://{host}:{self.port}/" + (f"#token={token}" if token else "")


def parse_listen(text: str) -> ListenAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` (host defaults to 127.0.0.1).

    Raises ValueError with a message naming what is wrong.
    """
    text = text.strip()
    if not text:
        raise ValueError("empty address; give [HOST:]PORT such as 127.0.0.1:8080")
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "127.0.0.1", text
    elif host.startswith("["):
        if not host.endswith("]"):
            raise ValueError(f"{text!r}: unclosed '[' in the IPv6 address")
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"{text!r}: write an IPv6 address in brackets, e.g. [::1]:8080")
    if not host:
        raise ValueError(f"{text!r}: empty host before ':'")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"{text!r}: port must be a number 1-65535, got {port_text!r}")
    if not _HOSTNAME.fullmatch(host):
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"{text!r}: {host!r} is neither an IP address nor a host "
                             "name") from None
    return ListenAddress(host, int(port_text))


def access_token(configured: str | None, address: ListenAddress,
                 generate: Callable[[], str]) -> tuple[str | None, bool]:
    """(the token pages must give, whether it was generated): one is always required beyond
    loopback."""
    if configured is not None or address.loopback:
        return configured, False
    return generate(), True


def is_loopback(host: str) -> bool:
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _host_of(netloc: str) -> str:
    return urlsplit("//" + netloc).hostname or ""


def check_request(host_header: str | None, origin: str | None, token_required: bool) -> str | None:
    """Why a WebSocket handshake is refused (403), or None to let it proceed."""
    if host_header is None:
        return "no Host header"
    if not token_required and not is_loopback(_host_of(host_header)):
        return (f"Host {host_header!r} is not a loopback name; set [web] token to use the "
                "console from other machines")
    if origin is not None:
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or parts.netloc.lower() != host_header.lower():
            return f"Origin {origin!r} is not this console's page ({host_header})"
    return None
