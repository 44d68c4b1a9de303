"""robotctl estop / release: the latched emergency stop, confirmed through the daemon's status."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from robotctl.cli import EXIT_OK, CommandFailed
from robotctl.session import key, open_session, put_json, require_alive

CONFIRM_TIMEOUT_S = 2.0


def _presses(estop: dict[str, Any]) -> int | None:
    """The status's e-stop press count, if it gives one (an older robotd does not)."""
    value = estop.get("presses")
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 \
        else None


def _estop_status(session: object, args: argparse.Namespace) -> dict[str, Any]:
    from robotctl.cmd_live import fetch_status

    status = fetch_status(session, args)
    estop = status.get("estop") if isinstance(status, dict) else None
    return estop if isinstance(estop, dict) else {}


def _send(args: argparse.Namespace, leaf: str, want_latched: bool) -> int:
    payload: dict[str, Any] = {"reason": args.reason[:200]} if args.reason else {}  # its bound
    with open_session(args) as session:
        require_alive(session, args)
        presses = _presses(_estop_status(session, args))
        if leaf == "release" and presses is not None:
            # The latch as seen: refused if someone presses the e-stop again before it acts
            # (and every resend below says the same, so none undoes a later press).
            payload["presses"] = presses
        deadline = time.monotonic() + CONFIRM_TIMEOUT_S
        while True:
            put_json(session, key(args, leaf), payload)  # idempotent: resent until confirmed
            estop = _estop_status(session, args)
            state = estop.get("latched")
            if state is want_latched:
                break
            now_presses = _presses(estop)
            if "presses" in payload and now_presses is not None \
                    and now_presses > payload["presses"]:
                raise CommandFailed(
                    f"release refused by {args.name}: the e-stop was pressed again (latched "
                    f"by {estop.get('source')}) since it was read; release again if that is "
                    "meant")
            if time.monotonic() > deadline:
                raise CommandFailed(
                    f"{leaf} sent to {args.name} but its status still says "
                    f"latched={state} after {CONFIRM_TIMEOUT_S} s: is this session allowed "
                    f"to publish on robot/{args.name}/{leaf}?"
                )
    if args.json:
        print(json.dumps({"name": args.name, "latched": want_latched}))
    else:
        print(f"{args.name}: e-stop {'latched' if want_latched else 'released'}"
              + ("" if want_latched else "; the robot waits for a new command"))
    return EXIT_OK


def cmd_estop(args: argparse.Namespace) -> int:
    return _send(args, "estop", True)


def cmd_release(args: argparse.Namespace) -> int:
    return _send(args, "release", False)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estop", help="latch the emergency stop (holds until release)")
    p.add_argument("reason", nargs="?", default=None, help="why, for the log and status")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_estop)
    p = sub.add_parser("release", help="release the e-stop; the robot waits for a new command")
    p.add_argument("reason", nargs="?", default=None, help="why, for the log")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_release)
