"""``robotctl step``/``tune`` on the bus: send one tune request, record until the daemon ends it.

The recording (``wheels``, ``odom`` for the mode, ``events`` for the experiment's end) becomes a
:class:`~robotd.tuning_trace.Trace`; the daemon's status gives the control period.
"""

from __future__ import annotations

import argparse
import json
import queue
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from robotctl.live_config import controller_section, positive_number
from robotctl.session import TuneKeepAlive, Unreachable, key, put_json

if TYPE_CHECKING:
    from robotd.tuning_trace import Trace

START_TIMEOUT_S = 2.0
"""The daemon answers a tune within a tick or two: tune_started, or a rejection."""
END_GRACE_S = 2.0
DEFAULT_PERIOD = 0.1


@dataclass
class _Recorder:
    """What the Zenoh callbacks hand over (thread-safe queues; parsed on the main thread)."""

    wheels: queue.Queue[Any] = field(default_factory=queue.Queue)
    odom: queue.Queue[Any] = field(default_factory=queue.Queue)
    events: queue.Queue[Any] = field(default_factory=queue.Queue)


def _decode(sample: Any) -> Any:
    try:
        return json.loads(sample.payload.to_bytes())
    except ValueError:
        return None


def _drain(q: queue.Queue[Any]) -> list[Any]:
    items = []
    while True:
        try:
            items.append(q.get_nowait())
        except queue.Empty:
            return items


class ExperimentFailed(Exception):
    """The daemon refused or aborted the experiment; the message says why."""


def _is_tune_event(event: Any) -> bool:
    if not isinstance(event, dict):
        return False
    kind, text = event.get("kind"), str(event.get("text", ""))
    if kind in ("tune_started", "tune_done", "tune_aborted"):
        return True
    return kind == "rejected" and (event.get("key") == "tune" or text.startswith("tune"))


def run_experiment(
    session: Any, args: argparse.Namespace, payload: dict[str, Any], period: float
) -> Trace:
    """Send one tune request, record until the daemon ends it, return the trace."""
    from robotd.core.controller import Tune
    from robotd.tuning_trace import trace_from_wheels

    rec = _Recorder()
    subs = [
        session.declare_subscriber(key(args, "wheels"), lambda s: rec.wheels.put(_decode(s))),
        session.declare_subscriber(key(args, "odom"), lambda s: rec.odom.put(_decode(s))),
        session.declare_subscriber(key(args, "events"), lambda s: rec.events.put(_decode(s))),
    ]
    wheels: list[dict[str, Any]] = []
    modes: dict[int, str] = {}
    end = ""
    try:
        time.sleep(0.1)  # let the subscriptions reach the router before the request
        put_json(session, key(args, "tune"), payload)
        alive = TuneKeepAlive(session, key(args, "tune/alive"))
        started = False
        start = time.monotonic()
        deadline = start + START_TIMEOUT_S
        while True:
            alive.beat()
            try:
                event = rec.events.get(timeout=0.05)
            except queue.Empty:
                event = None
            if _is_tune_event(event):
                kind = event["kind"]
                if kind == "rejected":
                    raise ExperimentFailed(f"robotd refused the experiment: {event.get('text')}")
                if kind == "tune_started":
                    started = True
                    deadline = time.monotonic() + payload["duration"] + END_GRACE_S
                else:
                    end = f"{kind}: {event.get('text', '')}"
                    time.sleep(2 * period)  # the last ticks' wheels messages are in flight
                    break
            if time.monotonic() > deadline:
                if not started:
                    raise ExperimentFailed(
                        f"robotd did not start the experiment within {START_TIMEOUT_S} s "
                        f"(no tune_started on {key(args, 'events')}: does this robotd "
                        f"subscribe to {key(args, 'tune')}?)"
                    )
                # Started and never ended: the daemon died or stopped answering. The trace is
                # cut short, and figures from it would pass for a whole experiment's.
                put_json(session, key(args, "stop"), {})
                raise ExperimentFailed(
                    f"no end of the experiment from robotd within "
                    f"{payload['duration'] + END_GRACE_S:g} s of its start (is it still "
                    "running?): stop sent, nothing measured")
    except KeyboardInterrupt:
        put_json(session, key(args, "stop"), {})
        raise ExperimentFailed("interrupted: stop sent") from None
    finally:
        for sub in subs:
            sub.undeclare()
    for msg in _drain(rec.odom):
        if isinstance(msg, dict) and isinstance(msg.get("tick"), int):
            modes[msg["tick"]] = str(msg.get("mode"))
    for msg in _drain(rec.wheels):
        if not isinstance(msg, dict):
            continue
        tune_info = msg.get("tune")
        if tune_info is not None or modes.get(msg.get("tick", -1)) == "tuning":
            wheels.append(msg)
    wheels.sort(key=lambda m: m.get("tick", 0))
    tune = Tune(
        wheel=payload["wheel"],
        experiment=payload["experiment"],
        target=payload["target"],
        amplitude=payload["amplitude"],
        duration=payload["duration"],
        t=0.0,
        kp=payload.get("kp"),
        hysteresis=payload.get("hysteresis", 0.0),
        bias=payload.get("bias"),
    )
    trace = trace_from_wheels(tune, wheels, period, end)
    if end.startswith("tune_aborted"):
        why = alive.explain(end.split(": ", 1)[1])
        raise ExperimentFailed(f"the experiment was aborted: {why}")
    return trace


def _status(session: Any, args: argparse.Namespace) -> dict[str, Any]:
    from robotctl.cmd_live import fetch_status

    return fetch_status(session, args) or {}


def _period(status: dict[str, Any]) -> float:
    loop = status.get("loop")
    period = loop.get("period") if isinstance(loop, dict) else None
    return float(period) if isinstance(period, int | float) and period > 0 else DEFAULT_PERIOD


def _counts_per_rev(session: Any, args: argparse.Namespace) -> float | None:
    """The wheel's encoder counts per revolution from the live config (None if unknown)."""
    from robotctl.cmd_live import _query_json

    try:
        reply = _query_json(session, key(args, "config"), timeout=1.0)
    except (Unreachable, ValueError):
        return None
    return positive_number(controller_section(reply, "geometry"), f"counts_per_rev_{args.wheel}")


def is_simulated(status: dict[str, Any]) -> bool:
    """Whether the daemon drives the simulated base (``robotd --sim``): its status says so
    (``sim``). Nothing else counts: a real robot's port or firmware may well name "sim"
    (a port by-id of a "Sim..." board had made a real robot pass for the simulator)."""
    return status.get("sim") is True

