"""The robot base firmware's behaviour as a sans-I/O object: host bytes + time in, bytes out.

It does what ``firmware/robot_base`` does on the wire (schemas/serial-protocol.md): Hello at boot
and in reply to HelloRequest, Telemetry every ``telemetry_period_ms`` (or TelemetryBatch frames
after ConfigureBatch, ``batch.Batcher``), a watchdog that zeroes the
motors when MotorCommands stop, PWM clamping to +-255 with a flag, Configure/Ack, Ping/Pong,
ResetCounts/Ack, and Error frames for requests it cannot accept. The motors and encoders are
``plant``. Device time is kept in integer microseconds so that deadlines (watchdog, telemetry)
fall exactly where a test expects them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from robotd.protocol import (
    DEFAULT_TELEMETRY_PERIOD_MS,
    DEFAULT_WATCHDOG_MS,
    DELIMITER,
    PROTOCOL_VERSION,
    PWM_LIMIT,
    Ack,
    Capability,
    Configure,
    ConfigureBatch,
    Error,
    ErrorCode,
    FrameError,
    Hello,
    HelloRequest,
    Message,
    MessageType,
    MotorCommand,
    Ping,
    Pong,
    ResetCounts,
    Telemetry,
    TelemetryBatch,
    TelemetryFlags,
    cobs_decode,
    configure_batch_problem,
    configure_problem,
    decode_frame,
    encode,
)
from robotd.protocol.messages import MAX_ENCODED, MIN_FRAME

from . import plant
from .batch import Batcher, Sample
from .plant import PlantInput, PlantParams, PlantState, Pose
from .wiring import Wiring

FIRMWARE_VERSION = (1, 1, 0)  # behaves as firmware/robot_base 1.1.0
FIRMWARE_VERSION_NO_BATCH = (1, 0, 0)  # ... or, with telemetry_batches=False, as 1.0.0
# As firmware 1.0.0 (0x000F): its counts are x2 decoded (both edges of channel A), and so are
# the plant's `counts_per_rev` (counts as reported per wheel revolution). 1.1.0 adds batches.
CAPABILITIES_NO_BATCH = (
    Capability.ENCODER_QUADRATURE
    | Capability.ENCODER_BOTH_EDGES
    | Capability.RESET_COUNTS
    | Capability.CONFIGURE
)
CAPABILITIES = CAPABILITIES_NO_BATCH | Capability.TELEMETRY_BATCH
_HOST_TYPES = frozenset(
    {
        MessageType.HELLO_REQUEST,
        MessageType.MOTOR_COMMAND,
        MessageType.CONFIGURE,
        MessageType.PING,
        MessageType.RESET_COUNTS,
        MessageType.CONFIGURE_BATCH,
    }
)
PWM_HISTORY_LEN = 10_000


def _int32(value: int) -> int:
    """Wrap like the firmware's int32 counters."""
    return (value + 0x8000_0000) % 0x1_0000_0000 - 0x8000_0000


class GroundTruth(NamedTuple):
    """A consistent snapshot of the simulated world, for tests."""

    time: float  # s since the simulation started (not reset by reboots)
    mcu_us: int  # device clock, as it would appear in Telemetry
    state: PlantState  # wheel angles/speeds (rad, rad/s) and the true pose
    counts: tuple[int, int]  # what the encoders read now (after ResetCounts/reboot offsets)
    pwm: tuple[int, int]  # PWM applied now
    flags: TelemetryFlags
    telemetry_sent: int
    boots: int


@dataclass
class DeviceCounters:
    frames_rx: int = 0
    bad_frames_rx: int = 0
    errors_sent: int = 0
    telemetry_sent: int = 0  # Telemetry and TelemetryBatch frames
    samples_taken: int = 0  # encoder samples (one per Telemetry, several per batch)
    hellos_sent: int = 0
    motor_commands: int = 0
    watchdog_trips: int = 0
    boots: int = 0
    samples_skipped: int = 0  # taken in time the host could not see (skip_to_us), not sent


@dataclass
class SimDevice:
    """Firmware model. Not thread-safe by itself; `SimBase` serialises access with a lock."""

    params: PlantParams = field(default_factory=PlantParams)
    protocol_version: int = PROTOCOL_VERSION  # set to another value to simulate a wrong firmware
    firmware_version: tuple[int, int, int] | None = None  # None: as the capabilities say
    telemetry_batches: bool = True  # False: firmware 1.0.0, one Telemetry per sample
    stall_telemetry: bool = False  # fault: keep running but send no Telemetry
    load: tuple[float, float] = (0.0, 0.0)  # N*m load torque on (left, right) wheel
    wiring: Wiring = field(default_factory=Wiring)  # motors/encoders to channels (faults)
    # The clock at the start, for a device already up that long (a test of a clock past 2^31
    # us needs no 36 min wait); every later boot restarts it from 0.
    start_mcu_us: int = 0
    counters: DeviceCounters = field(default_factory=DeviceCounters)
    pwm_history: deque[tuple[float, int, int]] = field(
        default_factory=lambda: deque(maxlen=PWM_HISTORY_LEN)
    )

    def __post_init__(self) -> None:
        self.state = PlantState()
        self.sim_us = 0  # µs since simulation start, never reset
        self._out = bytearray()
        self._rx = bytearray()
        self._rx_discarding = False
        if not (isinstance(self.start_mcu_us, int) and 0 <= self.start_mcu_us < 0x1_0000_0000):
            raise ValueError(f"start_mcu_us must be 0..2^32-1 us, got {self.start_mcu_us!r}")
        self.boot()
        self.boot_us -= self.start_mcu_us

    # ------------------------------------------------------------------ lifecycle
    def boot(self) -> None:
        """Power-on / reset: counts, clock, config and sequence numbers restart; Hello is sent."""
        self.counters.boots += 1
        self.powered = True
        self.boot_us = self.sim_us
        self.telemetry_period_ms = DEFAULT_TELEMETRY_PERIOD_MS
        self.watchdog_ms = DEFAULT_WATCHDOG_MS
        self.pwm = (0, 0)
        self.flags = TelemetryFlags.JUST_BOOTED
        self.last_motor_seq = 0
        self.last_command_us = self.sim_us  # the watchdog counts from boot
        self.watchdog_tripped = False
        self.seq = 0
        self._rx.clear()
        self._rx_discarding = False
        self.count_offset = self._raw_counts()
        # The firmware's first loop() samples at once: a Telemetry right after the Hello.
        self.next_telemetry_us = self.sim_us
        self.batcher = Batcher()  # batches off until a ConfigureBatch
        self._record_pwm()
        self._out += DELIMITER  # ends any partial frame the host holds (spec §2)
        self._send(self._hello())

    reboot = boot

    def power_off(self) -> None:
        """No power: the H-bridge stops driving, nothing is sent until the next boot()."""
        self.powered = False
        self._apply_pwm((0, 0))
        self._out.clear()

    # ------------------------------------------------------------------ I/O surface
    def receive(self, data: bytes) -> None:
        """Bytes from the host, arriving at the current device time. Never raises."""
        if not self.powered:
            return
        start = 0
        while start <= len(data):
            end = data.find(0, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._rx_discarding:
                self._rx += chunk
                if len(self._rx) > MAX_ENCODED:  # bounded buffer, like the firmware's
                    self._rx.clear()
                    self._rx_discarding = True
                    self._bad_frame()
            if end < 0:
                break
            if self._rx_discarding:
                self._rx_discarding = False
            elif self._rx:
                self._handle_encoded(bytes(self._rx))
                self._rx.clear()
            start = end + 1

    def advance(self, dt: float) -> None:
        """Let `dt` seconds pass: the plant moves, the watchdog and telemetry fire on time."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
        self.advance_to_us(self.sim_us + round(dt * 1e6))

    def advance_to_us(self, end_us: int) -> None:
        if not self.powered:
            self._step_plant(end_us)  # the wheels coast down; the MCU does nothing
            return
        while self.sim_us < end_us:
            next_us = min(end_us, self.next_telemetry_us)
            # A stalled MCU sends no batch: its due time stays behind and must not hold the
            # clock there (it is sent once the stall ends).
            batch_due = None if self.stall_telemetry else self.batcher.due_us()
            if batch_due is not None:
                next_us = min(next_us, max(batch_due, self.sim_us))
            if not self.watchdog_tripped:
                next_us = min(next_us, self.last_command_us + self.watchdog_ms * 1000)
            self._step_plant(next_us)
            self._run_timers()
        self._run_timers()

    def skip_to_us(self, end_us: int) -> None:
        """Let time the host could not see pass (the machine suspended, the process stopped):
        as ``advance_to_us`` until the watchdog has zeroed the motors, then the plant in closed
        form where its path is one arc (``plant.step_long``), and the samples of that time
        taken (the noise draws stay those of each sample) but not sent (``samples_skipped``):
        a host asleep for an hour had cost ~70 s of 1 ms steps and 180 000 frames."""
        if self.powered and not self.watchdog_tripped:
            self.advance_to_us(min(end_us, self.last_command_us + self.watchdog_ms * 1000))
        if end_us <= self.sim_us:
            return
        pwm_left, pwm_right = self.wiring.wheel_pwm(self.pwm)
        inputs = PlantInput(pwm_left, pwm_right, self.load[0], self.load[1])
        self.state = plant.step_long(self.params, self.state, inputs,
                                     (end_us - self.sim_us) / 1e6)
        self.sim_us = end_us
        if not self.powered:
            return
        period = self.telemetry_period_ms * 1000
        if self.next_telemetry_us <= end_us:
            missed = (end_us - self.next_telemetry_us) // period + 1
            self.next_telemetry_us += missed * period
            self.counters.samples_taken += missed
            self.counters.samples_skipped += missed
        self.batcher.skip(end_us)

    def take_output(self) -> bytes:
        """Bytes the device has sent since the last call."""
        out = bytes(self._out)
        self._out.clear()
        return out

    def set_load(self, left: float, right: float) -> None:
        """Load torque per wheel, N*m: finite (a NaN would stop the plant for good)."""
        load = (float(left), float(right))
        if not all(math.isfinite(x) for x in load):
            raise ValueError(f"load must be finite N*m, got {load!r}")
        self.load = load

    @property
    def mcu_us(self) -> int:
        return (self.sim_us - self.boot_us) % 0x1_0000_0000

    def counts(self) -> tuple[int, int]:
        raw = self._raw_counts()
        return (_int32(raw[0] - self.count_offset[0]), _int32(raw[1] - self.count_offset[1]))

    def truth(self) -> Pose:
        """The true pose (the plant's), cheap: no copy of the rest of the world."""
        return self.state.pose

    def snapshot(self) -> GroundTruth:
        return GroundTruth(
            time=self.sim_us / 1e6,
            mcu_us=self.mcu_us,
            state=self.state,
            counts=self.counts(),
            pwm=self.pwm,
            flags=self.flags,
            telemetry_sent=self.counters.telemetry_sent,
            boots=self.counters.boots,
        )

    # ------------------------------------------------------------------ internals
    def _raw_counts(self) -> tuple[int, int]:
        wheels = plant.encoder_counts(self.params, self.state, self.counters.samples_taken)
        return self.wiring.channel_counts(wheels)

    def _step_plant(self, to_us: int) -> None:
        if to_us > self.sim_us:
            pwm_left, pwm_right = self.wiring.wheel_pwm(self.pwm)
            inputs = PlantInput(pwm_left, pwm_right, self.load[0], self.load[1])
            self.state = plant.step(self.params, self.state, inputs, (to_us - self.sim_us) / 1e6)
            self.sim_us = to_us

    def _run_timers(self) -> None:
        now = self.sim_us
        sampled: Sample | None = None
        if not self.watchdog_tripped and now - self.last_command_us >= self.watchdog_ms * 1000:
            self.watchdog_tripped = True
            self.counters.watchdog_trips += 1
            self.flags |= TelemetryFlags.WATCHDOG_TRIPPED
            self._apply_pwm((0, 0))
        if now >= self.next_telemetry_us:
            # A late tick (big advance) sends one frame and re-phases, as a busy MCU loop would.
            period = self.telemetry_period_ms * 1000
            missed = (now - self.next_telemetry_us) // period
            self.next_telemetry_us += (missed + 1) * period
            if not self.stall_telemetry:
                sampled = self._sample()
                if self.batcher.on:
                    self._send_batches(self.batcher.sampled(sampled, now))
                else:
                    self._send_telemetry(sampled)
        due = self.batcher.due_us()
        if due is not None and now >= due and not self.stall_telemetry:
            # A sample scheduled for this very moment is the fresh one the frame ends with.
            self._send_batches(self.batcher.due(None if sampled else self._sample(), now))

    def _sample(self) -> Sample:
        """(mcu_us, left, right, the status at this sample) (flags are taken when sent)."""
        left, right = self.counts()
        self.counters.samples_taken += 1
        return (self.mcu_us, left, right, (self.last_motor_seq, self.pwm[0], self.pwm[1]))

    def _send_batches(self, frames: list[list[Sample]]) -> None:
        """A TelemetryBatch per frame: the status at its newest sample, the flags now."""
        for samples in frames:
            self._sent_frame(TelemetryBatch.from_samples(samples, int(self.flags), *samples[-1][3]))

    def _send_telemetry(self, sample: Sample) -> None:
        mcu_us, left, right, status = sample
        self._sent_frame(Telemetry(mcu_us, left, right, int(self.flags), *status))

    def _sent_frame(self, message: Telemetry | TelemetryBatch) -> None:
        self._send(message)
        self.counters.telemetry_sent += 1
        self.flags &= ~TelemetryFlags.RX_ERROR  # "since the previous Telemetry"

    def _send(self, message: Message) -> None:
        self._out += encode(message, self.seq)
        self.seq = (self.seq + 1) % 256
        if isinstance(message, Hello):
            self.counters.hellos_sent += 1
        elif isinstance(message, Error):
            self.counters.errors_sent += 1

    def _hello(self) -> Hello:
        default = FIRMWARE_VERSION if self.telemetry_batches else FIRMWARE_VERSION_NO_BATCH
        major, minor, patch = self.firmware_version or default
        capabilities = CAPABILITIES if self.telemetry_batches else CAPABILITIES_NO_BATCH
        return Hello(
            protocol_version=self.protocol_version,
            fw_major=major,
            fw_minor=minor,
            fw_patch=patch,
            capabilities=int(capabilities),
            telemetry_period_ms=self.telemetry_period_ms,
            watchdog_ms=self.watchdog_ms,
        )

    def _apply_pwm(self, pwm: tuple[int, int]) -> None:
        if pwm != self.pwm:
            self.pwm = pwm
            self._record_pwm()

    def _record_pwm(self) -> None:
        self.pwm_history.append((self.sim_us / 1e6, self.pwm[0], self.pwm[1]))

    def _bad_frame(self) -> None:
        self.counters.bad_frames_rx += 1
        self.flags |= TelemetryFlags.RX_ERROR

    def _handle_encoded(self, encoded: bytes) -> None:
        try:
            frame = decode_frame(encoded)
        except FrameError as e:
            self._bad_frame()
            if e.kind in ("bad_length", "unknown_type"):
                raw = cobs_decode(encoded)
                # A runt (< 4 bytes) also counts as bad_length, but was never CRC-checked: its
                # type and seq cannot be trusted, so it gets no reply (spec §3, Error).
                if len(raw) >= MIN_FRAME:
                    code = (
                        ErrorCode.BAD_LENGTH if e.kind == "bad_length" else ErrorCode.UNKNOWN_TYPE
                    )
                    self._send(Error(rejected_type=raw[0], rejected_seq=raw[1], code=int(code)))
            return
        self.counters.frames_rx += 1
        self._handle(frame.seq, frame.message)

    def _handle(self, seq: int, message: Message) -> None:
        unknown = isinstance(message, ConfigureBatch) and not self.telemetry_batches
        if message.TYPE not in _HOST_TYPES or unknown:  # a device->host type, or 1.0.0's
            self._bad_frame()
            self._reject(message, seq, ErrorCode.UNKNOWN_TYPE)
        elif isinstance(message, MotorCommand):
            self._motor_command(seq, message)
        elif isinstance(message, HelloRequest):
            self.flags &= ~TelemetryFlags.JUST_BOOTED
            self._send(self._hello())  # always: the host learns what the device speaks
            if message.protocol_version != self.protocol_version:  # after it, as the firmware
                self._reject(message, seq, ErrorCode.VERSION_MISMATCH)
        elif isinstance(message, Configure):
            if configure_problem(message) is not None:
                self._reject(message, seq, ErrorCode.BAD_VALUE)
                return
            self.telemetry_period_ms = message.telemetry_period_ms
            self.watchdog_ms = message.watchdog_ms
            self.next_telemetry_us = self.sim_us + self.telemetry_period_ms * 1000
            self._send(Ack(acked_type=int(MessageType.CONFIGURE), acked_seq=seq))
        elif isinstance(message, ConfigureBatch):
            if configure_batch_problem(message) is not None:
                self._reject(message, seq, ErrorCode.BAD_VALUE)
                return
            # The samples held go first, as the batch they were meant for.
            self._send_batches(self.batcher.flush(self.sim_us))
            self.batcher.configure(message.frame_period_ms, message.lead_ms, self.sim_us)
            self._send(Ack(acked_type=int(MessageType.CONFIGURE_BATCH), acked_seq=seq))
        elif isinstance(message, Ping):
            self._send(Pong(token=message.token))
        elif isinstance(message, ResetCounts):
            # Samples with the old counts go before the Ack, those after it have the new ones.
            self._send_batches(self.batcher.flush(self.sim_us))
            self.count_offset = self._raw_counts()
            self._send(Ack(acked_type=int(MessageType.RESET_COUNTS), acked_seq=seq))

    def _reject(self, message: Message, seq: int, code: ErrorCode) -> None:
        self._send(Error(rejected_type=int(message.TYPE), rejected_seq=seq, code=int(code)))

    def _motor_command(self, seq: int, cmd: MotorCommand) -> None:
        self.counters.motor_commands += 1
        left = max(-PWM_LIMIT, min(PWM_LIMIT, cmd.left))
        right = max(-PWM_LIMIT, min(PWM_LIMIT, cmd.right))
        if (left, right) != (cmd.left, cmd.right):
            self.flags |= TelemetryFlags.PWM_CLAMPED
        else:
            self.flags &= ~TelemetryFlags.PWM_CLAMPED
        self.flags &= ~TelemetryFlags.WATCHDOG_TRIPPED
        self.watchdog_tripped = False
        self.last_command_us = self.sim_us
        self.last_motor_seq = seq
        self.batcher.motor_command(self.sim_us)
        self._apply_pwm((left, right))
