"""The two output adapters every daemon has: the Zenoh bus and the MCAP log.

Each renders a :class:`robotd.snapshot.Snapshot` (and the status and events) into its own
format; neither computes anything of its own.
"""

from __future__ import annotations

import math
from functools import partial
from typing import TYPE_CHECKING, Any

from robotd.logs import records
from robotd.snapshot import Snapshot

if TYPE_CHECKING:
    from robotd.bus import Bus
    from robotd.logs.api import LogSink, Payload

STATUS_HEARTBEAT_S = 60.0
"""A ``/status`` record at least this often, so its counters are in the log too."""


class BusOutput:
    """``odom`` and ``wheels`` every tick (and ``sim/truth`` in --sim), ``status`` at 1 Hz,
    ``events`` as they come."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus

    def on_tick(self, snap: Snapshot) -> None:
        self.bus.publish("odom", snap.odom)
        self.bus.publish("wheels", snap.wheels)
        if snap.truth_payload is not None:
            self.bus.publish("sim/truth", snap.truth_payload)

    def on_status(self, status: dict[str, Any]) -> None:
        self.bus.publish("status", status)

    def on_event(self, event: dict[str, Any]) -> None:
        self.bus.publish("events", event)


class LogOutput:
    """The MCAP topics a tick produces, at the tick's Unix time, each value written once.

    Per tick: ``/control/input`` (exact, with the telemetry frames of the tick and the seq of
    the MotorCommand sent, whose PWM is in ``/wheels``), ``/odom``, ``/wheels`` and ``/tf``
    (derived, rounded: see :mod:`robotd.logs.records`). Every record is framed and indexed in
    the file (~25 bytes each), so fewer records per tick is most of the size. ``/status`` is
    written when it changes beyond its clocks and work counters, and at least every
    :data:`STATUS_HEARTBEAT_S`.
    """

    def __init__(self, sink: LogSink) -> None:
        self.sink = sink
        self._status_key: dict[str, Any] | None = None
        self._status_logged = -math.inf

    def on_tick(self, snap: Snapshot) -> None:
        # Rendered by the writer thread (robotd.logs.api.Payload): the snapshot's values are
        # never changed after the tick, and the rounding then costs the loop nothing.
        t, out = snap.stamp_ns, snap.output
        tick: list[tuple[str, Payload, int]] = [
            ("/control/input", partial(_control_input, snap), t),
            ("/odom", partial(records.odom_record, snap.odom), t),
            ("/wheels", partial(records.wheels_record, snap.wheels), t),
            ("/tf", partial(records.tf_record, t, out.x, out.y, out.theta), t),
        ]
        if snap.truth_payload is not None:
            tick.append(("/sim/truth", snap.truth_payload, t))
        self.sink.log_many(tick)

    def on_status(self, status: dict[str, Any]) -> None:
        stamp = status["stamp"]
        key = records.status_key(status)
        if key == self._status_key and stamp - self._status_logged < STATUS_HEARTBEAT_S:
            return
        self._status_key, self._status_logged = key, stamp
        self.sink.log("/status", status, int(stamp * 1e9))

    def on_event(self, event: dict[str, Any]) -> None:
        self.sink.log("/events", event, int(event["stamp"] * 1e9))


def _control_input(snap: Snapshot) -> dict[str, Any]:
    return records.control_input(snap.tick, snap.tick_input.to_dict(), snap.serial,
                                 snap.motor_seq)
