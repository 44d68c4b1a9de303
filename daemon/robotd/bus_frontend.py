"""The Zenoh front-end: bus samples and queries in, calls on the command port out.

Runs on the loop (the bus hands batches of :class:`robotd.bus.Inbound` over from Zenoh's
threads). Parsing and wire-format checks happen here; everything else (values, latch,
priorities, caps) is the port's and the inbox's, as for every other front-end.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from robotd.bus import Bus, Inbound
from robotd.commands import CommandPort
from robotd.messages import (
    CmdVel,
    ConfigChange,
    EstopRequest,
    Goal,
    PayloadError,
    parse_input,
)

log = logging.getLogger(__name__)

SOURCE = "zenoh"


class ZenohFrontEnd:
    def __init__(self, bus: Bus, port: CommandPort, status: Callable[[], dict[str, Any]]):
        self.bus = bus
        self.port = port
        self.status = status

    def on_inbound(self, items: list[Inbound]) -> None:
        for item in items:
            try:
                self._handle(item)
            except Exception:  # a bug in handling one input must not stop the daemon
                log.exception("handling %s failed", item.key)
                self.port.reject(SOURCE, item.key, "internal error while handling it "
                                 "(see the daemon log)")
                if item.query is not None:
                    self.bus.reply_err(item.query, {"error": "internal error"})

    def before_tick(self) -> None:
        """The samples that waited for this tick (:meth:`robotd.bus.Bus.drain`): they act at
        this tick."""
        self.bus.drain()

    def _handle(self, item: Inbound) -> None:
        key, port = item.key, self.port
        if key == "stop":
            port.stop(SOURCE, item.size)  # any payload: a stop is never refused
            return
        if key == "estop":
            port.estop(SOURCE, _reason(item.payload), at=item.received)  # any payload
            return
        if key == "tune/alive":
            port.tune_alive(SOURCE, at=item.received)  # any payload, as a stop
            return
        if key == "config":
            self._config(item)
            return
        if key == "status":
            assert item.query is not None
            self.bus.reply(item.query, self.status(), short="status")
            return
        if item.payload is None:
            port.reject(SOURCE, key, f"payload too large: {item.size} bytes")
            return
        try:
            # Stamped with their arrival, not this tick: the deadman counts from then.
            if key == "cmd_vel":
                msg = parse_input(CmdVel, item.payload)
                port.cmd_vel(SOURCE, msg.linear, msg.angular, at=item.received)
            elif key == "goal":
                goal = parse_input(Goal, item.payload)
                port.goal(SOURCE, goal.x, goal.y, goal.theta, at=item.received)
            elif key == "tune":
                port.tune(SOURCE, item.payload, at=item.received)
            elif key == "release":
                request = EstopRequest()
                if item.payload.strip():
                    request = parse_input(EstopRequest, item.payload)
                port.release(SOURCE, request.reason, at=item.received, presses=request.presses)
        except PayloadError as exc:
            port.reject(SOURCE, key, str(exc))

    def _config(self, item: Inbound) -> None:
        query = item.query
        assert query is not None
        if (item.payload is None and item.size == 0) or (
                item.payload is not None and not item.payload.strip()):
            self.bus.reply(query, self.port.live_config())  # a plain get
            return
        try:
            if item.payload is None:
                raise PayloadError(f"payload too large: {item.size} bytes")
            change = parse_input(ConfigChange, item.payload)
        except PayloadError as exc:
            self.port.reject_config(SOURCE, str(exc))
            self.bus.reply_err(query, {"error": str(exc)})
            return

        def answer(reply: dict[str, Any] | None, error: str | None) -> None:
            if reply is not None:
                self.bus.reply(query, reply)
            else:
                self.bus.reply_err(query, {"error": error})

        try:
            self.port.propose_config(SOURCE, {"controller": change.controller}, answer)
        except PayloadError as exc:  # counted and announced by the port
            self.bus.reply_err(query, {"error": str(exc)})


def _reason(payload: bytes | None) -> str | None:
    """The reason of an e-stop payload if it is a valid one; otherwise none (still latches)."""
    if not payload or not payload.strip():
        return None
    try:
        return EstopRequest.model_validate_json(payload).reason
    except (ValidationError, json.JSONDecodeError):
        return None

