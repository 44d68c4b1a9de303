"""The firmware's telemetry batches (spec §3, ConfigureBatch), over device time in µs.

Sans-I/O and shared by nothing else: ``SimDevice`` asks it what to send; the firmware implements
the same three rules in C (``rb_batcher`` in firmware/robot_base/protocol.c). A sample is
``(mcu_us, left, right, ...)``: what follows the counts (the device's status at the sample)
rides along.
"""

from __future__ import annotations

from typing import Any

from robotd.protocol import BATCH_STEP_US_MAX, MAX_BATCH, batch_step

Sample = tuple[Any, ...]

_STEP_COUNTS = (-0x8000, 0x7FFF)


def _fits(older: Sample, newer: Sample) -> bool:
    """Can `older` be written as a step back from `newer` (u16 µs, i16 counts)?"""
    dt, d_left, d_right = batch_step(older, newer)
    lo, hi = _STEP_COUNTS
    return dt <= BATCH_STEP_US_MAX and lo <= d_left <= hi and lo <= d_right <= hi


class Batcher:
    """Holds samples while batches are on and says which frames to send, oldest samples first."""

    def __init__(self) -> None:
        self.frame_period_us = 0  # 0: off, every sample is its own Telemetry
        self.lead_us = 0
        self.held: list[Sample] = []
        self._last_frame_us = 0
        self._command_due_us: int | None = None  # the frame a MotorCommand asked for

    @property
    def on(self) -> bool:
        return self.frame_period_us > 0

    def configure(self, frame_period_ms: int, lead_ms: int, now_us: int) -> None:
        """Apply a valid ConfigureBatch (after :meth:`flush`: what is held goes first)."""
        self.frame_period_us, self.lead_us = frame_period_ms * 1000, lead_ms * 1000
        self._last_frame_us, self._command_due_us = now_us, None

    def motor_command(self, now_us: int) -> None:
        """The newest MotorCommand since the last frame sets when the next one is due."""
        if self.on:
            self._command_due_us = now_us + self.frame_period_us - self.lead_us

    def due_us(self) -> int | None:
        """Device time at which the next frame is due (rule 1), or None while off."""
        if not self.on:
            return None
        if self._command_due_us is not None:
            return self._command_due_us
        return self._last_frame_us + self.frame_period_us

    def sampled(self, sample: Sample, now_us: int) -> list[list[Sample]]:
        """A scheduled sample: the frames to send now (rules 2 and 3)."""
        frames = []
        if self.held and not _fits(self.held[-1], sample):
            frames.append(self._frame(now_us))
        self.held.append(sample)
        if len(self.held) == MAX_BATCH:
            frames.append(self._frame(now_us))
        return frames

    def due(self, fresh: Sample | None, now_us: int) -> list[list[Sample]]:
        """The frame is due: `fresh`, taken now, joins the held samples as the newest (None: the
        newest held one was taken now)."""
        frames = [] if fresh is None else self.sampled(fresh, now_us)
        return frames + ([self._frame(now_us)] if self.held else [])

    def skip(self, now_us: int) -> None:
        """Time the host could not see went by (``SimDevice.skip_to_us``): the held samples
        are lost with it, the frames keep their phase (rule 1), no command is pending."""
        self.held = []
        self._command_due_us = None
        if self.on and now_us >= self._last_frame_us + self.frame_period_us:
            periods = (now_us - self._last_frame_us) // self.frame_period_us
            self._last_frame_us += periods * self.frame_period_us

    def flush(self, now_us: int) -> list[list[Sample]]:
        """The held samples as a frame of their own, now (before a ConfigureBatch or a
        ResetCounts is answered)."""
        return [self._frame(now_us)] if self.held else []

    def _frame(self, now_us: int) -> list[Sample]:
        frame, self.held = self.held, []
        self._last_frame_us, self._command_due_us = now_us, None
        return frame
