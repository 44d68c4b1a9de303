"""``[HOST:]PORT`` listen addresses of the optional servers (web console, Foxglove), pure."""

from __future__ import annotations

import ipaddress
import re
from typing import NamedTuple

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain"})
_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"{_LABEL}(?:\.{_LABEL})*")


class ListenAddress(NamedTuple):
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


def parse_listen(text: str, *, any_port: bool = False) -> ListenAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` (host defaults to 127.0.0.1); with
    ``any_port`` port 0 (any free one) is allowed too.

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
    low = 0 if any_port else 1
    if not port_text.isdigit() or not low <= int(port_text) <= 65535:
        raise ValueError(f"{text!r}: port must be a number {low}-65535, got {port_text!r}")
    if not _HOSTNAME.fullmatch(host):
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"{text!r}: {host!r} is neither an IP address nor a host "
                             "name") from None
    return ListenAddress(host, int(port_text))


def is_loopback(host: str) -> bool:
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
