"""Has the device restarted under us? From its Telemetry: the JUST_BOOTED flag and its clock.

Sans-I/O. The third sign, an unsolicited boot Hello, is seen by the session, which then calls
``rebooted``. Every delivered sample gets the reboot epoch, and the first one after a reboot
``rebooted=True``, so that a reader re-baselines its counts (they restarted from 0).
"""

from __future__ import annotations

from .actions import TelemetrySample
from .messages import Telemetry, TelemetryFlags

# Two mcu_us readings are ordered by their int32 difference only while less than half the
# clock's 2^32 us wrap (35.8 min) lies between them; after a longer outage it cannot tell.
CLOCK_COMPARABLE = 0x8000_0000 / 1e6 - 60.0

# Plain ints: arithmetic on an IntFlag member costs ~1 µs, and this runs per sample.
_JUST_BOOTED = int(TelemetryFlags.JUST_BOOTED)


def _int32(value: int) -> int:
    return (value + 0x8000_0000) % 0x1_0000_0000 - 0x8000_0000


class RebootWatch:
    def __init__(self) -> None:
        self.epoch = 0  # reboots detected so far
        self._flag_next = False  # the next sample is the first after a reboot
        self._baseline: int | None = None  # mcu_us of the last sample (kept across connections)
        self._baseline_at = 0.0  # host time it arrived
        self._booted_cleared = False  # JUST_BOOTED seen cleared on this connection

    def new_connection(self) -> None:
        # Samples in flight before our HelloRequest still carry JUST_BOOTED.
        self._booted_cleared = False

    def rebooted(self) -> None:
        self.epoch += 1
        self._flag_next = True
        self._booted_cleared = False
        self._baseline = None

    def check(self, t: Telemetry, now: float) -> str | None:
        """Why `t` shows a reboot since the previous sample, or None."""
        if not t.flags & _JUST_BOOTED:
            self._booted_cleared = True
        elif self._booted_cleared:  # cleared by our HelloRequest, now set again
            return "Telemetry with JUST_BOOTED"
        if (
            self._baseline is not None
            and now - self._baseline_at < CLOCK_COMPARABLE
            and _int32(t.mcu_us - self._baseline) < 0
        ):
            return f"device clock went back (mcu_us {self._baseline} -> {t.mcu_us})"
        return None

    def sample(
        self, seq: int, t: Telemetry, now: float, earlier: tuple[tuple[int, int, int], ...] = ()
    ) -> TelemetrySample:
        """The sample to deliver for `t` (after ``check``), with the older samples of its frame."""
        sample = TelemetrySample(t, seq, now, rebooted=self._flag_next, epoch=self.epoch,
                                 earlier=earlier)
        self._flag_next = False
        self._baseline, self._baseline_at = t.mcu_us, now
        return sample
