"""What the link delivered since the previous tick, handed to the next one in one piece: the
encoder samples (the controller's ``telemetry`` and ``earlier``), the device epoch they belong
to, and each frame's header for that tick's ``/control/input`` record."""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

from robotd.core import controller as core
from robotd.link import TelemetrySample

SERIAL_PENDING_MAX = 1000
"""Telemetry frames kept for the next tick's log record at most."""
SAMPLES_PENDING_MAX = 1000
"""Encoder samples kept for the next tick at most: a stalled loop drops the oldest (the pose
then takes one longer chord over the gap)."""


class TickSamples(NamedTuple):
    telemetry: core.Telemetry | None  # the newest sample (None: none came)
    earlier: tuple[core.Telemetry, ...]  # the others, oldest first
    epoch: int  # device reboots the link had seen when the newest came
    serial: tuple[dict[str, Any], ...]  # the frames' headers, in arrival order


class SampleBuffer:
    """Samples in as the link delivers them (``add``), out once a tick (``take``)."""

    def __init__(self) -> None:
        self._samples: deque[core.Telemetry] = deque(maxlen=SAMPLES_PENDING_MAX)
        self._samples_epoch = 0
        self._epoch = 0  # the epoch of the samples the last tick took
        self._serial: list[dict[str, Any]] = []

    def clear(self) -> None:
        """A new connection: its counts are not continuous with the old one's."""
        self._samples.clear()

    def add(self, sample: TelemetrySample) -> None:
        t = sample.telemetry
        if sample.epoch != self._samples_epoch:  # the device restarted: its counts did too
            self._samples.clear()
            self._samples_epoch = sample.epoch
        self._samples.extend(core.Telemetry(*e) for e in sample.earlier)
        self._samples.append(core.Telemetry(t.mcu_us, t.left, t.right))
        # Logged with the next tick's /control/input (one record, not one per frame; the
        # samples themselves are in its telemetry/earlier); the bound only matters if the loop
        # stalls while frames keep coming.
        if len(self._serial) < SERIAL_PENDING_MAX:
            frame = {"seq": sample.seq, "received": round(sample.received, 6),
                     "flags": int(t.flags), "last_motor_seq": t.last_motor_seq,
                     "pwm_left": t.pwm_left, "pwm_right": t.pwm_right}
            if sample.earlier:
                frame["samples"] = len(sample.earlier) + 1
            self._serial.append(frame)

    def take(self) -> TickSamples:
        samples, telemetry = self._samples, None
        if samples:
            telemetry = samples.pop()
            self._epoch = self._samples_epoch
        earlier = tuple(samples)
        samples.clear()
        serial, self._serial = tuple(self._serial), []
        return TickSamples(telemetry, earlier, self._epoch, serial)
