"""Does the firmware apply what the host commands? Judged from the device's own Telemetry.

Sans-I/O: the session tells it each MotorCommand it sends (seq, PWM, time) and each Telemetry it
receives (time passed in); it answers with a verdict change, if any. Facts used, all reported by
the firmware itself (``schemas/serial-protocol.md`` §3, Telemetry):

- ``last_motor_seq`` names the newest MotorCommand the device received, and ``pwm_left`` /
  ``pwm_right`` the PWM it applies now: for one of our commands they must be that command's
  PWM clamped to +-255, unless the watchdog zeroed them;
- WATCHDOG_TRIPPED: no MotorCommand reached the device for its watchdog time. While the host
  keeps sending (its next command followed within the watchdog time) that means commands were
  lost on the way; when the host stopped sending it is the watchdog doing its job;
- RX_ERROR: the device dropped at least one bad frame since its previous Telemetry.

A verdict needs ``samples`` judged samples in a row, so one frame in flight at a change (a
Telemetry sampled just before our command arrived) never flips it. Samples that prove nothing
(no command of ours acknowledged yet, the host silent) leave it as it is.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

from .messages import PWM_LIMIT, Telemetry, TelemetryFlags

# Motor commands remembered for matching ``last_motor_seq``: at 10 Hz, 6 s. Far fewer than the
# 256 sequence numbers, so a seq in here names one command.
SENT_MEMORY = 64

# Plain ints: arithmetic on an IntFlag member costs ~1 µs, and this runs per sample.
_RX_ERROR = int(TelemetryFlags.RX_ERROR)
_WATCHDOG_TRIPPED = int(TelemetryFlags.WATCHDOG_TRIPPED)


class FirmwareReport(NamedTuple):
    """What the firmware's telemetry says about the host's commands (last known).

    ``applying`` is the debounced verdict; ``watchdog_tripped`` and ``pwm_mismatch`` are what
    the newest judged sample showed; the counts are cumulative over the link's life.
    """

    applying: bool = True
    watchdog_tripped: bool = False
    pwm_mismatch: bool = False
    host_frames_dropped: int = 0  # Telemetry samples with RX_ERROR (each: >= 1 frame dropped)
    reboots: int = 0


class _Sent(NamedTuple):
    seq: int
    left: int
    right: int
    at: float  # host time it was written


class Verdict(NamedTuple):
    """A change of ``applying``: the event kind and a sentence saying why."""

    applying: bool
    detail: str


def _clamp(pwm: int) -> int:
    return max(-PWM_LIMIT, min(PWM_LIMIT, pwm))


class FirmwareWatch:
    def __init__(self, samples: int = 2) -> None:
        if samples < 1:
            raise ValueError(f"FirmwareWatch samples must be >= 1, got {samples!r}")
        self.samples = samples
        self.applying = True
        self.watchdog_tripped = False
        self.pwm_mismatch = False
        self.host_frames_dropped = 0
        self._dropped_at_verdict = 0
        self._sent: deque[_Sent] = deque(maxlen=SENT_MEMORY)
        self._streak = 0  # judged samples in a row disagreeing with `applying`

    def report(self, reboots: int) -> FirmwareReport:
        return FirmwareReport(
            applying=self.applying,
            watchdog_tripped=self.watchdog_tripped,
            pwm_mismatch=self.pwm_mismatch,
            host_frames_dropped=self.host_frames_dropped,
            reboots=reboots,
        )

    def forget_commands(self) -> None:
        """A new connection or a device reboot: its last_motor_seq no longer names ours."""
        self._sent.clear()
        self._streak = 0

    def sent(self, seq: int, left: int, right: int, now: float) -> None:
        self._sent.append(_Sent(seq, left, right, now))

    def observe(self, t: Telemetry, now: float, watchdog_s: float) -> Verdict | None:
        """One Telemetry received at `now`, the device's watchdog being `watchdog_s`."""
        if t.flags & _RX_ERROR:
            self.host_frames_dropped += 1
        problem = self._judge(t, now, watchdog_s)
        if problem is None:
            return None
        ok = problem == ""
        if ok == self.applying:
            self._streak = 0
            return None
        self._streak += 1
        if self._streak < self.samples:
            return None
        self._streak = 0
        self.applying = ok
        dropped = self.host_frames_dropped - self._dropped_at_verdict
        self._dropped_at_verdict = self.host_frames_dropped
        if ok:
            return Verdict(True, f"device applies host commands again: {self._applied(t)}")
        if dropped:
            problem += f"; {dropped} Telemetry samples reported host frames dropped (RX_ERROR)"
        return Verdict(False, problem)

    def _judge(self, t: Telemetry, now: float, watchdog_s: float) -> str | None:
        """'' if the sample shows our command applied, a problem sentence, or None (no proof)."""
        tripped = bool(t.flags & _WATCHDOG_TRIPPED)
        newest_first = range(len(self._sent) - 1, -1, -1)
        index = next((i for i in newest_first if self._sent[i].seq == t.last_motor_seq), None)
        if index is None:
            # None of our remembered commands reached the device. A trip proves it only if we
            # have been sending for longer than the watchdog time, and still are.
            if (
                tripped
                and self._sent
                and now - self._sent[0].at > watchdog_s
                and now - self._sent[-1].at < watchdog_s
            ):
                self.watchdog_tripped, self.pwm_mismatch = True, False
                return "device watchdog tripped: none of the host's MotorCommands arrived"
            return None
        cmd = self._sent[index]
        if tripped:
            following = self._sent[index + 1] if index + 1 < len(self._sent) else None
            if following is None or following.at - cmd.at >= watchdog_s:
                return None  # the host itself went quiet: the watchdog did its job
            self.watchdog_tripped, self.pwm_mismatch = True, False
            return (
                f"device watchdog tripped after MotorCommand seq {cmd.seq}, although the host "
                f"sent seq {following.seq} {following.at - cmd.at:.3f} s later "
                f"(watchdog {watchdog_s:.3f} s): host commands are lost"
            )
        self.watchdog_tripped = False
        expected = (_clamp(cmd.left), _clamp(cmd.right))
        if (t.pwm_left, t.pwm_right) != expected:
            self.pwm_mismatch = True
            return (
                f"device applies PWM ({t.pwm_left}, {t.pwm_right}) after MotorCommand seq "
                f"{cmd.seq}, which commanded {expected}"
            )
        self.pwm_mismatch = False
        return ""

    @staticmethod
    def _applied(t: Telemetry) -> str:
        return f"MotorCommand seq {t.last_motor_seq} applied as PWM ({t.pwm_left}, {t.pwm_right})"
