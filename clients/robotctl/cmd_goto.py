"""robotctl goto: send a go-to-pose goal, confirmed by the daemon; with --wait, follow it to
its end (reached, aborted, or stopped at the timeout).

With ``--json`` stdout carries exactly one JSON document, whatever the end::

    {"goal": {...}, "result": "sent" | "reached" | "aborted" | "timeout" | "refused"
     | "interrupted", "event": {...} | null[, "error": "..."]}

and every other line goes to stderr, so that a script can parse stdout as it is. Exit codes
are those of the text mode: 0 for sent and reached, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from typing import Any

from robotctl.argtypes import finite, positive
from robotctl.cli import EXIT_FAILED, EXIT_OK
from robotctl.cmd_live import _decode, _fmt_pose, _number
from robotctl.confirm import Watch
from robotctl.session import fail, key, open_session, put_json, require_alive

SUCCESS = ("sent", "reached")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("goto", help="send a go-to-pose goal")
    p.add_argument("x", type=finite, help="goal x in odom, m")
    p.add_argument("y", type=finite, help="goal y in odom, m")
    p.add_argument("theta", type=finite, nargs="?", default=None, help="goal heading, rad")
    p.add_argument("--wait", action="store_true", help="wait until reached (exit 0) or aborted")
    p.add_argument("--timeout", type=positive, default=60.0, help="give up after S seconds")
    p.add_argument("--json", action="store_true",
                   help="one JSON document on stdout (goal, result, event); the rest on stderr")
    p.set_defaults(func=cmd_goto)


def _event_kind(event: Any) -> str:
    return str(event.get("kind", "")) if isinstance(event, dict) else ""


def _say(args: argparse.Namespace, text: str) -> None:
    """A line for the user: stdout, or stderr with --json (stdout is the document's)."""
    print(text, file=sys.stderr if args.json else sys.stdout, flush=True)


def _end(args: argparse.Namespace, goal: dict[str, float], result: str,
         event: dict[str, Any] | None = None, error: str | None = None) -> int:
    """The exit code of ``result``; with --json, its document on stdout."""
    if args.json:
        doc: dict[str, Any] = {"goal": goal, "result": result, "event": event}
        if error is not None:
            doc["error"] = error
        print(json.dumps(doc), flush=True)
    return EXIT_OK if result in SUCCESS else EXIT_FAILED


def cmd_goto(args: argparse.Namespace) -> int:
    goal: dict[str, float] = {"x": args.x, "y": args.y}
    if args.theta is not None:
        goal["theta"] = args.theta
    events: queue.Queue[Any] = queue.Queue()
    odoms: queue.Queue[Any] = queue.Queue()
    with open_session(args) as session:
        require_alive(session, args)
        subs = [
            session.declare_subscriber(key(args, "events"), lambda s: events.put(_decode(s))),
            session.declare_subscriber(key(args, "odom"), lambda s: odoms.put(_decode(s))),
        ]
        try:
            with Watch(session, key(args, "")) as watch:
                put_json(session, key(args, "goal"), goal)
                why = watch.until(lambda odom: _same_goal(odom.get("goal"), goal), "goal",
                                  accepted="goal_accepted")
            if why is not None:
                error = f"goal not taken by {args.name}: {why}"
                fail(error)
                return _end(args, goal, "refused", error=error)
            _say(args, f"goal sent to {args.name}: {json.dumps(goal)}")
            if not args.wait:
                return _end(args, goal, "sent")
            result, event = _wait_goal(args, goal, events, odoms, session)
            if result == "timeout":
                error = f"timed out after {args.timeout} s: goal not reached, stop sent"
                _say(args, f"\n{error}")
                return _end(args, goal, result, error=error)
            if not args.json:
                print(f"\n{result}: {json.dumps(event)}")
            return _end(args, goal, result, event)
        except KeyboardInterrupt:  # in the confirmation too: the goal may already be driving
            put_json(session, key(args, "stop"), {})
            _say(args, "\ninterrupted: stop sent")
            return _end(args, goal, "interrupted", error="interrupted: stop sent")
        finally:
            for sub in subs:
                sub.undeclare()


def _same_goal(active: Any, goal: dict[str, float]) -> bool:
    return isinstance(active, dict) and all(active.get(k) == v for k, v in goal.items())


def _wait_goal(
    args: argparse.Namespace,
    goal: dict[str, float],
    events: queue.Queue[Any],
    odoms: queue.Queue[Any],
    session: Any,
) -> tuple[str, dict[str, Any] | None]:
    """How the goal ended: ("reached" | "aborted", its event), or ("timeout", None) with a
    stop sent."""
    deadline = time.monotonic() + args.timeout
    last_print = 0.0
    # Events of other goals come on the same key (the one ours preempted is aborted just
    # before ours is accepted): ours begins with its goal_accepted, and the first end after
    # it is ours (a later goal would abort ours first).
    accepted = f"x={goal['x']!r} y={goal['y']!r} "
    ours = False
    while time.monotonic() < deadline:
        try:
            event = events.get(timeout=0.1)
        except queue.Empty:
            event = None
        kind = _event_kind(event)
        if kind == "goal_accepted" and str(event.get("text", "")).startswith(accepted):
            ours = True
        elif ours and kind == "goal_reached":
            return "reached", event
        elif ours and kind == "goal_aborted":
            return "aborted", event
        odom = None
        while not odoms.empty():
            odom = odoms.get_nowait()
        if isinstance(odom, dict) and time.monotonic() - last_print > 0.5 and not args.json:
            x, y = _number(odom.get("x")), _number(odom.get("y"))
            dist = ("?" if x is None or y is None
                    else f"{math.hypot(goal['x'] - x, goal['y'] - y):.3f}")
            print(f"\r{_fmt_pose(odom)}  distance {dist} m   ", end="", flush=True)
            last_print = time.monotonic()
    put_json(session, key(args, "stop"), {})  # not reached in time: it does not drive on
    return "timeout", None
