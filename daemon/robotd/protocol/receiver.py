"""Device bytes -> good frames, with the link's receive counters and sequence-gap tracking."""

from __future__ import annotations

from typing import Literal

from .actions import LinkCounters
from .framing import Decoder, Frame
from .messages import Hello, Telemetry, TelemetryBatch

Seen = Literal["boot", "repeat", "new"]


class Receiver:
    """Sans-I/O. ``feed`` decodes and counts what was rejected; ``track`` is called for each
    good frame (fed or not) and tells whether it is a boot Hello."""

    def __init__(self, counters: LinkCounters | None = None) -> None:
        self.counters = counters if counters is not None else LinkCounters()
        self.reset()

    def reset(self) -> None:
        """A new connection: partial frames and the sequence expectation are forgotten."""
        self.decoder = Decoder()
        self._errors_seen = (0, 0, 0)  # bad CRC, bad COBS, other decode errors
        self._last_seq: int | None = None

    def feed(self, data: bytes) -> list[Frame]:
        """Good frames in `data` (any chunking); never raises."""
        frames = self.decoder.feed(data)
        st = self.decoder.stats
        errors = (st.bad_crc, st.bad_cobs, st.bad_length + st.unknown_type + st.oversized)
        crc, cobs, other = self._errors_seen
        self._errors_seen = errors
        c = self.counters
        c.bytes_rx += len(data)
        c.crc_errors += errors[0] - crc
        c.cobs_errors += errors[1] - cobs
        c.decode_errors += errors[2] - other
        return frames

    def track(self, frame: Frame) -> Seen:
        """Count one good frame and the device frames lost before it: ``"boot"`` for a boot
        Hello, ``"repeat"`` for the seq of the frame before it (to be dropped: judged twice,
        one tripped sample would count as two), else ``"new"``."""
        c = self.counters
        c.frames += 1
        if isinstance(frame.message, (Telemetry, TelemetryBatch)):
            c.telemetry += 1
        # The boot Hello has seq 0 (spec §3); a reply numbered 0 follows a 255.
        boot = isinstance(frame.message, Hello) and frame.seq == 0 and self._last_seq != 255
        if boot:
            self._last_seq = frame.seq  # a boot restarts the device's numbering
            return "boot"
        last, self._last_seq = self._last_seq, frame.seq
        if last is None:
            return "new"
        step = (frame.seq - last) % 256
        if step == 0:
            c.frames_repeated += 1
            return "repeat"
        if step < 128:  # more than 127 frames lost in a row is a loss, and a new connection
            c.frames_missing += step - 1
        else:  # behind: reordered on the way, or the device restarted without a boot Hello
            c.frames_behind += 1  # (its next frames follow this one: delivered, not dropped)
        return "new"
