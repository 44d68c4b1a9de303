"""Has the device restarted under us? From its Telemetry: the JUST_BOOTED flag and its clock.

Sans-I/O. The third sign, a boot Hello, is seen by the session, which then calls ``rebooted``.
Every delivered sample gets the reboot epoch, and the first one after a reboot
``rebooted=True``, so that a reader re-baselines its counts (they restarted from 0).

Within a connection the clock must not go back. Across a reconnect (an Uno resets when its
port is opened) that is not enough: from an old clock above 2^31 us (up 35.8-71.6 min) a clock
restarted near 0 reads as later. There the first sample is checked against the clock predicted
from the last one and the host time between them.
"""

from __future__ import annotations

from .actions import TelemetrySample
from .messages import Telemetry, TelemetryFlags

# Two mcu_us readings are ordered by their int32 difference only while less than half the
# clock's 2^32 us wrap (35.8 min) lies between them; after a longer outage it cannot tell.
CLOCK_COMPARABLE = 0x8000_0000 / 1e6 - 60.0

# How far the first sample of a connection may be from the predicted clock, s: each sample may
# be up to one telemetry period (at most 1 s) old when its frame arrives, plus host latency;
# and the device's ceramic resonator against the host's clock (usually a few tenths of a
# percent; 2 % leaves margin, as a false reboot only loses the travel over the outage).
RECONNECT_SLACK = 2.0
RECONNECT_DRIFT = 0.02
_HALF_WRAP_US = 0x8000_0000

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
        self._first = True  # no sample delivered on this connection yet

    @property
    def has_baseline(self) -> bool:
        """A sample was delivered since the last reboot seen: a reboot now moves the counts."""
        return self._baseline is not None

    def new_connection(self) -> None:
        # Samples in flight before our HelloRequest still carry JUST_BOOTED.
        self._booted_cleared = False
        self._first = True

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
        if self._first and self._baseline is not None:
            why = self._unexpected_clock(t.mcu_us, now)
            if why is not None:
                return why
        if (
            self._baseline is not None
            and now - self._baseline_at < CLOCK_COMPARABLE
            and _int32(t.mcu_us - self._baseline) < 0
        ):
            return f"device clock went back (mcu_us {self._baseline} -> {t.mcu_us})"
        return None

    def _unexpected_clock(self, mcu_us: int, now: float) -> str | None:
        """The first sample of a connection is far from the clock predicted from the last one.
        Only here: within a connection a host stall reads buffered frames late, and arrival
        times predict nothing; a new connection's first sample follows a handshake."""
        assert self._baseline is not None
        elapsed = now - self._baseline_at
        tolerance_us = (RECONNECT_SLACK + RECONNECT_DRIFT * max(elapsed, 0.0)) * 1e6
        if tolerance_us >= _HALF_WRAP_US:  # after ~30 h away every clock value is possible
            return None
        expected = (self._baseline + round(elapsed * 1e6)) % 0x1_0000_0000
        if abs(_int32(mcu_us - expected)) <= tolerance_us:
            return None
        return f"device clock {mcu_us} us, expected ~{expected} after {elapsed:.2f} s"

    def sample(
        self, seq: int, t: Telemetry, now: float, earlier: tuple[tuple[int, int, int], ...] = ()
    ) -> TelemetrySample:
        """The sample to deliver for `t` (after ``check``), with the older samples of its frame."""
        sample = TelemetrySample(t, seq, now, rebooted=self._flag_next, epoch=self.epoch,
                                 earlier=earlier)
        self._flag_next = False
        self._first = False
        self._baseline, self._baseline_at = t.mcu_us, now
        return sample
