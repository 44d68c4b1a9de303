"""The ``status`` payload (output_messages.Status), assembled from the daemon's parts."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from robotd import __version__
from robotd.link import LinkState
from robotd.protocol import PROTOCOL_VERSION
from robotd.snapshot import goal_payload
from robotd.ticker import Window

if TYPE_CHECKING:
    from robotd.bus import Bus
    from robotd.commands import CommandPort
    from robotd.config import Settings
    from robotd.core.tick_io import TickOutput
    from robotd.link import Link
    from robotd.logs.api import LogSink
    from robotd.ticker import DeadlineTicker


_LINK_STATES = {LinkState.UP: "up", LinkState.CONNECTING: "connecting",
                LinkState.HANDSHAKE: "connecting"}


def status_payload(
    *, settings: Settings, started: float, port: str, sim: bool, commands: CommandPort,
    sink: LogSink, link: Link | None, bus: Bus | None, ticker: DeadlineTicker | None,
    work: Window, out: TickOutput | None, controller_rejected: int,
) -> dict[str, Any]:
    # the newest Hello of any version: during a version mismatch, the firmware to reflash
    hello = link.seen_hello if link is not None else None
    firmware = None if hello is None else f"{hello.fw_major}.{hello.fw_minor}.{hello.fw_patch}"
    inbox = commands.inbox
    return {
        "stamp": time.time(),
        "name": settings.name,
        "version": __version__,
        "uptime": time.monotonic() - started,
        "mode": out.mode if out is not None else "starting",
        "sim": sim,
        "firmware": firmware,
        "link": {
            "state": "down" if link is None else _LINK_STATES.get(link.state, "down"),
            "port": port,
            "firmware": firmware,
            "protocol": None if hello is None else hello.protocol_version,
            "compatible": None if hello is None else hello.protocol_version == PROTOCOL_VERSION,
            # what the connection up now sends: the session keeps the last one's until the next
            "batches": link is not None and link.up and link.batching,
            "telemetry_period_ms": link.in_force[0] if link is not None and link.up else None,
            "watchdog_ms": link.in_force[1] if link is not None and link.up else None,
            "reason": link.reason if link is not None else None,
            "detail": link.counters.as_dict() if link is not None else {},
            "firmware_report": None
            if link is None
            else link.firmware_report._asdict(),
        },
        "loop": {
            "period": settings.controller.period,
            "ticks": ticker.ticks if ticker else 0,
            "late": ticker.late if ticker else 0,
            "missed": ticker.missed if ticker else 0,
            "lateness": (ticker.lateness if ticker else Window()).stats_ms(),
            "work": work.stats_ms(),
        },
        "errors": {
            "rejected": dict(commands.rejected),
            "rejected_total": sum(commands.rejected.values()),
            "rejected_by_source": dict(commands.rejected_by_source),
            "controller_rejected": controller_rejected,
            "events_suppressed": commands.limiter.suppressed,
            "bus_dropped": bus.stats.dropped_queue_full if bus else 0,
            "commands_dropped": inbox.counters.dropped_flood,
            "inbox": inbox.counters.as_dict(),
            "bus_publish_errors": bus.stats.publish_errors if bus else 0,
            "link_last_error": link.last_error if link is not None else None,
        },
        "log": sink.status(),
        "goal": goal_payload(out.goal) if out is not None else None,
        "config_revision": commands.revision,
        "estop": inbox.estop_state.to_dict(),
        "twins": sorted(bus.twins) if bus else [],
        "motion_lock": commands.motion_lock,
    }


def status_line(status: dict[str, Any]) -> str:
    """systemd's ``STATUS=`` (what `systemctl status` shows): the mode, the link, the loop's
    counts, and what keeps the robot still or unlogged when it is so (a latched e-stop had
    shown as only `mode stop`)."""
    loop = status["loop"]
    line = (f"mode {status['mode']}, link {status['link']['state']}, {loop['ticks']} ticks, "
            f"{loop['late']} late, {loop['missed']} missed")
    estop = status["estop"]
    if estop["latched"]:
        line += f", E-STOP latched by {estop['source']}"
    if status.get("motion_lock"):
        line += ", motion locked: no wiring check passed"
    log = status["log"]
    if log["state"] == "off":
        line += f", log off: {log.get('error') or 'see the journal'}"
    return line
