"""Where the console listens and who may use it (pure: text in, values out).

Rules: a page from beyond loopback needs the token; a configured token is required on loopback
too. Without a token (loopback only) the ``Host`` header must name a loopback host, so that a
web site the user visits cannot reach the robot by rebinding its own name to 127.0.0.1; and a
browser's ``Origin`` must always be the page's own host, so that another site's script cannot
open the socket (browsers send ``Origin`` on every WebSocket, a script cannot forge it).
"""

from __future__ import annotations

from collections.abc import Callable
from urllib.parse import urlsplit

from robotd.listen import ListenAddress, is_loopback


def access_token(configured: str | None, address: ListenAddress,
                 generate: Callable[[], str]) -> tuple[str | None, bool]:
    """(the token pages must give, whether it was generated): one is always required beyond
    loopback."""
    if configured is not None or address.loopback:
        return configured, False
    return generate(), True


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
