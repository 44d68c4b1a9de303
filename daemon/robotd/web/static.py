"""The page's files, read once at start and served from memory by the WebSocket server.

Every response forbids framing (a hidden E-STOP under another site's page), inline scripts and
any origin but this one (``default-src 'self'``), so the page works offline by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

SOCKET_PATH = "/ws"

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
SECURITY_HEADERS: tuple[tuple[str, str], ...] = (
    ("Content-Security-Policy",
     "default-src 'self'; connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'; "
     "base-uri 'none'; form-action 'none'"),
    ("X-Content-Type-Options", "nosniff"),
    ("X-Frame-Options", "DENY"),
    ("Referrer-Policy", "no-referrer"),
    ("Cache-Control", "no-cache"),
)


@dataclass(frozen=True, slots=True)
class StaticFile:
    body: bytes
    content_type: str


def load_files() -> dict[str, StaticFile]:
    """URL path -> file, for every file of ``static/`` ("/" is index.html)."""
    root = resources.files("robotd.web") / "static"
    files: dict[str, StaticFile] = {}
    for entry in root.iterdir():
        suffix = "." + entry.name.rpartition(".")[2]
        if entry.is_file() and suffix in _TYPES:
            files["/" + entry.name] = StaticFile(entry.read_bytes(), _TYPES[suffix])
    files["/"] = files["/index.html"]
    return files
