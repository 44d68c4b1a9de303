"""Opening a Zenoh session for robotctl, and finding the daemon on it.

Every live command goes through here so that "daemon not reachable" is detected the same way
and within the same bound (docs/robotctl.md: say so within 2 s, exit 1, never hang).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from robotctl.cli import CommandFailed

if TYPE_CHECKING:  # zenoh is imported lazily: `robotctl --help` should not pay for it
    import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
CONNECT_TIMEOUT_MS = 1000  # leaves room under the 2 s bound for the liveliness check
ALIVE_TIMEOUT_S = 0.8


class Unreachable(CommandFailed):
    """The router/daemon could not be reached; the message says where we looked."""


def key(args: argparse.Namespace, leaf: str) -> str:
    return f"robot/{args.name}/{leaf}"


def endpoints(args: argparse.Namespace) -> list[str]:
    return list(args.connect) if args.connect else [DEFAULT_ENDPOINT]


def make_config(args: argparse.Namespace) -> zenoh.Config:
    import zenoh

    if args.zenoh_config:
        try:
            config = zenoh.Config.from_file(args.zenoh_config)
        except Exception as exc:  # zenoh raises its own ZError with the parser's text
            raise Unreachable(f"cannot load Zenoh config {args.zenoh_config}: {exc}") from exc
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("scouting/multicast/enabled", "false")
    if args.connect or not args.zenoh_config:
        try:
            config.insert_json5("connect/endpoints", json.dumps(endpoints(args)))
        except Exception as exc:  # zenoh's ZError names the endpoint it could not parse
            raise Unreachable(f"not a Zenoh endpoint: {', '.join(endpoints(args))}: {exc}") \
                from exc
    config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    return config


@contextmanager
def open_session(args: argparse.Namespace) -> Iterator[zenoh.Session]:
    """A Zenoh session, always closed (an open session at exit hangs the interpreter)."""
    import zenoh

    config = make_config(args)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        where = args.zenoh_config or ", ".join(endpoints(args))
        raise Unreachable(f"cannot reach the Zenoh network at {where}: {exc}") from exc
    try:
        yield session
    finally:
        session.close()


def alive_robots(
    session: zenoh.Session, pattern: str = "*", timeout: float = ALIVE_TIMEOUT_S
) -> list[str]:
    """Names of robots whose `robot/<name>/alive` liveliness token is present."""
    names: list[str] = []
    for reply in session.liveliness().get(f"robot/{pattern}/alive", timeout=timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) == 3 and parts[1] not in names:
                names.append(parts[1])
    return sorted(names)


def require_alive(session: zenoh.Session, args: argparse.Namespace) -> None:
    alive = alive_robots(session)  # all of them, in the one query: the others are named
    if args.name not in alive:
        others = (f"; on the bus: {', '.join(alive[:8])}{' ...' if len(alive) > 8 else ''} "
                  "(--name NAME)" if alive else "")
        raise Unreachable(
            f"robotd '{args.name}' is not on the bus (no liveliness token robot/{args.name}/alive "
            f"via {args.zenoh_config or ', '.join(endpoints(args))}){others}"
        )


def put_json(session: zenoh.Session, key_expr: str, payload: dict[str, Any]) -> None:
    session.put(key_expr, json.dumps(payload))


TUNE_ALIVE_S = 0.2
"""How often a command that runs an experiment tells the daemon it is still there: the
daemon aborts the experiment ``controller.tune_deadman`` (1 s) after the last one."""


class TuneKeepAlive:
    """``tune/alive`` every :data:`TUNE_ALIVE_S` while an experiment runs: :meth:`beat` is
    called from the command's wait loop, so a robotctl that is killed, frozen or cut off
    from the robot stops sending, and the daemon ends the experiment."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._session, self._key = session, key_expr
        self._next = time.monotonic() + TUNE_ALIVE_S

    def beat(self) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._session.put(self._key, b"")
            self._next = now + TUNE_ALIVE_S

    def explain(self, end: str) -> str:
        """An abort's text, with where to look when the daemon missed keep-alives this
        robotctl sent: an ACL from before the key existed drops them without a word."""
        from robotd.core.experiments import DEADMAN_ABORT

        if DEADMAN_ABORT not in end:
            return end
        return (f"{end} (robotctl sent one every {TUNE_ALIVE_S:g} s: on a secured bus, does "
                f"the ACL allow {self._key}? docs/deploy.md)")


def fail(message: str) -> int:
    print(f"robotctl: {message}", file=sys.stderr)
    return 1
