"""The two output adapters every daemon has: the Zenoh bus and the MCAP log.

Each renders a :class:`robotd.snapshot.Snapshot` (and the status and events) into its own
format; neither computes anything of its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robotd.foxglove import frame_transform, pose_in_frame
from robotd.snapshot import Snapshot

if TYPE_CHECKING:
    from robotd.bus import Bus
    from robotd.logs.sink import LogSink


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
    """Every topic of the MCAP contract that a tick produces, at the tick's Unix time."""

    def __init__(self, sink: LogSink) -> None:
        self.sink = sink

    def on_tick(self, snap: Snapshot) -> None:
        sink, t, out = self.sink, snap.stamp_ns, snap.output
        if snap.motor_seq is not None:
            sink.log("/serial/motor", {"seq": snap.motor_seq, "left": out.pwm_left,
                                       "right": out.pwm_right}, t)
        sink.log("/control/input", {"tick": snap.tick, **snap.tick_input.to_dict()}, t)
        sink.log("/control/output", out.to_dict(), t)
        sink.log("/odom", snap.odom, t)
        sink.log("/wheels", snap.wheels, t)
        if snap.truth_payload is not None:
            sink.log("/sim/truth", snap.truth_payload, t)
        sink.log("/tf", frame_transform(t, out.x, out.y, out.theta), t)
        sink.log("/pose", pose_in_frame(t, out.x, out.y, out.theta), t)

    def on_status(self, status: dict[str, Any]) -> None:
        self.sink.log("/status", status, int(status["stamp"] * 1e9))

    def on_event(self, event: dict[str, Any]) -> None:
        self.sink.log("/events", event, int(event["stamp"] * 1e9))
