"""What the daemon tells: every event to every output adapter and the journal, and the events
of a tick, of a restored e-stop and of the end of a run, worded once here."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import Any

from robotd.core.tick_io import TickOutput, command_kind
from robotd.events import WARNING_KINDS, EventLimiter, event_payload
from robotd.inbox import Batch, EstopState
from robotd.snapshot import OutputAdapter

log = logging.getLogger("robotd")


class Announcer:
    """Events out: ``event()`` for one, the others for what a tick or a run's end says."""

    def __init__(self, outputs: Sequence[OutputAdapter], limiter: EventLimiter) -> None:
        self.outputs = outputs  # the daemon's list: adapters come and go (front-ends)
        self.limiter = limiter

    def event(self, kind: str, text: str, *, key: str | None = None,
              data: dict[str, Any] | None = None) -> None:
        payload = event_payload(time.time(), kind, text, key=key, data=data)
        for adapter in self.outputs:
            adapter.on_event(payload)
        # The link down (a port that never opens, a device gone) is a warning: it had been
        # INFO, and `journalctl -p warning` (docs/deploy.md) showed nothing of a missing board.
        down = kind == "link" and data is not None and data.get("up") is False
        level = logging.WARNING if kind in WARNING_KINDS or down else logging.INFO
        log.log(level, "event %s%s: %s", kind, f" [{key}]" if key else "", text)

    def tick_events(self, batch: Batch, out: TickOutput, now: float) -> None:
        """The inbox's notices (the latch, a release; not the refusals, which the command port
        announces) and the controller's events, each a command caused naming its sender.
        Those are announced 10 a second per source and kind: a client's flood of goals (each
        accepted, each preempting the last) had been 511 events in one tick, and the loop
        missed ten deadlines; one of e-stop and release pairs held it 1.1 s."""
        for notice in batch.notices:
            if notice.key is None and self.limiter.allow(f"{notice.source}/{notice.kind}", now):
                self.event(notice.kind, notice.text, data={"source": notice.source})
        for ev in out.events:
            data: dict[str, Any] = {"source": "controller"}
            text, key = ev.detail or ev.kind, None
            if ev.command is not None:  # who did it: four front-ends, several pages each
                by = data["by"] = batch.sources[ev.command]
                text += f" from {by}"
                if ev.kind == "rejected":  # the key, as a refusal at submission has (a client
                    key = command_kind(batch.commands[ev.command])  # waits on its own key's)
                if not self.limiter.allow(f"{by}/{ev.kind}", now):
                    continue
            self.event(ev.kind, text, key=key, data=data)

    def restored_estop(self, was: EstopState) -> None:
        by = f"{was.source}: {was.reason}" if was.reason else f"{was.source}"
        self.event("estop", f"e-stop still latched from the previous run ({by}): release it "
                   "to drive", data={"source": was.source, "restored": True})

    def end_of_run(self, why: str, zeroed: bool, out: TickOutput | None) -> None:
        """What a client waiting on the robot hears last: its goal or experiment ended (a
        `goto --wait` had shown a stale pose until its timeout), then why the daemon stops."""
        if out is not None and out.goal is not None:
            self.event("goal_aborted", f"robotd stopping ({why})", data={"source": "daemon"})
        if out is not None and out.tune is not None:
            self.event("tune_aborted", f"robotd stopping ({why})", data={"source": "daemon"})
        motors = "motors zeroed" if zeroed else (
            "the link is down: no zero sent, the firmware's watchdog stops the motors")
        self.event("stopping", f"robotd stopping ({why}): {motors}")


def crash_text(exc: BaseException) -> str:
    """The first error inside a task group's, as ``Kind: message``."""
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    return f"{type(exc).__name__}: {exc}"[:200]
