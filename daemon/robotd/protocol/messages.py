"""Messages of the serial protocol: one frozen dataclass per frame type, with its wire layout.

Layouts and meanings are specified in ``schemas/serial-protocol.md``; all integers little-endian.
Each class validates its fields against the wire type's range in ``__post_init__`` so that a bad
value fails where it is made (ValueError naming the field), never halfway through encoding.
"""

from __future__ import annotations

import enum
import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar

PROTOCOL_VERSION: int = 1
BAUD = 115200

# Largest payload a receiver accepts: a TelemetryBatch of MAX_BATCH samples is 62 bytes (every
# fixed-size payload is at most 19). Raw frame = type + seq + payload + CRC.
MAX_PAYLOAD: int = 64
HEADER_SIZE = 2
CRC_SIZE = 2
MIN_FRAME = HEADER_SIZE + CRC_SIZE
MAX_FRAME = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE  # 68 raw bytes
MAX_ENCODED = MAX_FRAME + 1  # COBS adds 1 byte per started 254 bytes: 69, plus the 0x00 delimiter

# Valid Configure ranges (the device answers Error BAD_VALUE outside them).
TELEMETRY_PERIOD_MS_RANGE = (5, 1000)
WATCHDOG_MS_RANGE = (50, 5000)
DEFAULT_TELEMETRY_PERIOD_MS = 20
DEFAULT_WATCHDOG_MS = 300
PWM_LIMIT = 255  # |MotorCommand| above this is clamped by the firmware and flagged
MAX_BATCH = 8  # samples in one TelemetryBatch
BATCH_STEP_US_MAX = 0xFFFF  # a batch sample's step from the next: a u16 of µs
BATCH_FRAME_PERIOD_MS_RANGE = (10, 1000)  # ConfigureBatch.frame_period_ms when not 0 (off)


class MessageType(enum.IntEnum):
    """Frame type byte. Host->device types are 0x01.., device->host types 0x81.. (bit 7 set)."""

    HELLO_REQUEST = 0x01
    MOTOR_COMMAND = 0x02
    CONFIGURE = 0x03
    PING = 0x04
    RESET_COUNTS = 0x05
    CONFIGURE_BATCH = 0x06
    HELLO = 0x81
    TELEMETRY = 0x82
    ACK = 0x83
    PONG = 0x84
    ERROR = 0x85
    TELEMETRY_BATCH = 0x86


class TelemetryFlags(enum.IntFlag):
    """Telemetry ``flags`` bits (uint16)."""

    NONE = 0
    WATCHDOG_TRIPPED = 1 << 0  # motors zeroed: no MotorCommand for watchdog_ms (until the next)
    PWM_CLAMPED = 1 << 1  # the last MotorCommand had |value| > 255 and was clamped
    JUST_BOOTED = 1 << 2  # set from boot until the first HelloRequest is received
    RX_ERROR = 1 << 3  # the device dropped a bad incoming frame since the previous Telemetry


class Capability(enum.IntFlag):
    """Hello ``capabilities`` bits (uint16)."""

    NONE = 0
    ENCODER_QUADRATURE = 1 << 0  # counts are signed using channel B
    ENCODER_BOTH_EDGES = 1 << 1  # counts on both edges of channel A: 2 counts per A cycle
    RESET_COUNTS = 1 << 2
    CONFIGURE = 1 << 3
    TELEMETRY_BATCH = 1 << 4  # ConfigureBatch / TelemetryBatch supported


class ErrorCode(enum.IntEnum):
    """Error ``code`` byte."""

    BAD_LENGTH = 1  # payload length wrong for the type
    UNKNOWN_TYPE = 2  # type not known (or not accepted in this direction)
    BAD_VALUE = 3  # a field out of its valid range (Configure)
    VERSION_MISMATCH = 4  # HelloRequest.protocol_version differs from the device's


_RANGES: dict[str, tuple[int, int]] = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "I": (0, 0xFFFFFFFF),
    "h": (-0x8000, 0x7FFF),
    "i": (-0x80000000, 0x7FFFFFFF),
}


class _Message:
    """Base: wire layout in ``LAYOUT`` (struct codes, one per field, in field order)."""

    TYPE: ClassVar[MessageType]
    LAYOUT: ClassVar[str]  # struct format without the "<"

    def __post_init__(self) -> None:
        for name, lo, hi in _checks(type(self)):
            value = getattr(self, name)
            if type(value) is not int and (isinstance(value, bool) or not isinstance(value, int)):
                raise ValueError(
                    f"{type(self).__name__}.{name} must be an int, got {type(value).__name__}"
                )
            if not lo <= value <= hi:
                raise ValueError(f"{type(self).__name__}.{name}={value} out of range {lo}..{hi}")

    def pack(self) -> bytes:
        """The payload bytes."""
        values = [getattr(self, name) for name, _, _ in _checks(type(self))]
        return _STRUCTS[self.TYPE].pack(*values)


@functools.cache
def _checks(cls: type[_Message]) -> tuple[tuple[str, int, int], ...]:
    """(field name, lowest, highest) of each field of a message class, in wire order (built
    once per class: a MotorCommand is made and packed every tick)."""
    return tuple((f.name, *_RANGES[code])
                 for f, code in zip(fields(cls), cls.LAYOUT, strict=True))


@dataclass(frozen=True)
class HelloRequest(_Message):
    TYPE: ClassVar[MessageType] = MessageType.HELLO_REQUEST
    LAYOUT: ClassVar[str] = "B"
    protocol_version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class Hello(_Message):
    TYPE: ClassVar[MessageType] = MessageType.HELLO
    LAYOUT: ClassVar[str] = "BBBBHHH"
    protocol_version: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    capabilities: int
    telemetry_period_ms: int
    watchdog_ms: int


@dataclass(frozen=True)
class MotorCommand(_Message):
    TYPE: ClassVar[MessageType] = MessageType.MOTOR_COMMAND
    LAYOUT: ClassVar[str] = "hh"
    left: int
    right: int


@dataclass(frozen=True)
class Configure(_Message):
    TYPE: ClassVar[MessageType] = MessageType.CONFIGURE
    LAYOUT: ClassVar[str] = "HH"
    telemetry_period_ms: int
    watchdog_ms: int


@dataclass(frozen=True)
class Ping(_Message):
    TYPE: ClassVar[MessageType] = MessageType.PING
    LAYOUT: ClassVar[str] = "I"
    token: int


@dataclass(frozen=True)
class Pong(_Message):
    TYPE: ClassVar[MessageType] = MessageType.PONG
    LAYOUT: ClassVar[str] = "I"
    token: int


@dataclass(frozen=True)
class ResetCounts(_Message):
    TYPE: ClassVar[MessageType] = MessageType.RESET_COUNTS
    LAYOUT: ClassVar[str] = ""


@dataclass(frozen=True)
class Ack(_Message):
    TYPE: ClassVar[MessageType] = MessageType.ACK
    LAYOUT: ClassVar[str] = "BB"
    acked_type: int
    acked_seq: int


@dataclass(frozen=True)
class Telemetry(_Message):
    TYPE: ClassVar[MessageType] = MessageType.TELEMETRY
    LAYOUT: ClassVar[str] = "IiiHBhh"
    mcu_us: int
    left: int
    right: int
    flags: int
    last_motor_seq: int
    pwm_left: int
    pwm_right: int


@dataclass(frozen=True)
class ConfigureBatch(_Message):
    """Telemetry batches: ``frame_period_ms`` 0 = one Telemetry per sample (the default at boot),
    else one TelemetryBatch per frame period, sent ``lead_ms`` before the host's next
    MotorCommand is due (spec §3)."""

    TYPE: ClassVar[MessageType] = MessageType.CONFIGURE_BATCH
    LAYOUT: ClassVar[str] = "HH"
    frame_period_ms: int
    lead_ms: int = 0


@dataclass(frozen=True)
class Error(_Message):
    TYPE: ClassVar[MessageType] = MessageType.ERROR
    LAYOUT: ClassVar[str] = "BBB"
    rejected_type: int
    rejected_seq: int
    code: int


# TelemetryBatch: the newest sample and the status, as in Telemetry, then the count n, then
# n - 1 steps back in time, each (dt_us u16, d_left i16, d_right i16) from the next newer sample.
BATCH_HEAD_LAYOUT = "IiiHBhhB"
BATCH_STEP_LAYOUT = "Hhh"
BATCH_HEAD_SIZE = struct.calcsize("<" + BATCH_HEAD_LAYOUT)  # 20
BATCH_STEP_SIZE = struct.calcsize("<" + BATCH_STEP_LAYOUT)  # 6
# One struct per sample count, so that a frame decodes with a single unpack call.
_BATCH_STRUCTS = {
    n: struct.Struct("<" + BATCH_HEAD_LAYOUT + BATCH_STEP_LAYOUT * (n - 1))
    for n in range(1, MAX_BATCH + 1)
}
_U32 = 1 << 32


def _wrap_i32(value: int) -> int:
    return (value + 0x8000_0000) % _U32 - 0x8000_0000


def batch_step(older: Sequence[int], newer: Sequence[int]) -> tuple[int, int, int]:
    """The step back from sample `newer` to `older`, each (mcu_us, left, right, ...): what a
    TelemetryBatch carries (a device batches `older` only if it fits the step's u16/i16)."""
    return ((newer[0] - older[0]) % _U32, _wrap_i32(newer[1] - older[1]),
            _wrap_i32(newer[2] - older[2]))


@dataclass(frozen=True)
class TelemetryBatch:
    """The samples of several sampling periods in one frame (sent while a ConfigureBatch has
    batches on). The head is the newest sample and the device's status at that sample, laid
    out as Telemetry; ``steps`` go back in time from it, newest first: step k is
    (dt_us, d_left, d_right) from the sample after it (mcu_us and counts wrap like Telemetry's)."""

    TYPE: ClassVar[MessageType] = MessageType.TELEMETRY_BATCH
    mcu_us: int
    left: int
    right: int
    flags: int
    last_motor_seq: int
    pwm_left: int
    pwm_right: int
    steps: tuple[tuple[int, int, int], ...] = ()

    def __post_init__(self) -> None:
        name = type(self).__name__
        head = (self.mcu_us, self.left, self.right, self.flags, self.last_motor_seq,
                self.pwm_left, self.pwm_right)
        for f, value, code in zip(fields(self), head, BATCH_HEAD_LAYOUT, strict=False):
            _check_int(f"{name}.{f.name}", value, code)
        if not isinstance(self.steps, tuple) or len(self.steps) >= MAX_BATCH:
            raise ValueError(f"{name}.steps must be a tuple of at most {MAX_BATCH - 1} steps")
        for k, step in enumerate(self.steps):
            if not isinstance(step, tuple) or len(step) != 3:
                raise ValueError(f"{name}.steps[{k}] must be (dt_us, d_left, d_right)")
            for label, value, code in zip(("dt_us", "d_left", "d_right"), step,
                                          BATCH_STEP_LAYOUT, strict=True):
                _check_int(f"{name}.steps[{k}].{label}", value, code)

    @classmethod
    def from_samples(cls, samples: Sequence[Sequence[int]], flags: int, last_motor_seq: int,
                     pwm_left: int, pwm_right: int) -> TelemetryBatch:
        """The batch of `samples`, (mcu_us, left, right, ...) each, oldest first, with the
        status of the newest: the inverse of :meth:`samples`."""
        newest = samples[-1]
        steps = tuple(batch_step(older, newer)
                      for older, newer in zip(reversed(samples[:-1]), reversed(samples[1:]),
                                              strict=True))
        return cls(newest[0], newest[1], newest[2], flags, last_motor_seq, pwm_left, pwm_right,
                   steps=steps)

    def pack(self) -> bytes:
        flat = [v for step in self.steps for v in step]
        return _BATCH_STRUCTS[len(self.steps) + 1].pack(
            self.mcu_us, self.left, self.right, self.flags, self.last_motor_seq,
            self.pwm_left, self.pwm_right, len(self.steps) + 1, *flat)

    def newest(self) -> Telemetry:
        """The head as a Telemetry: what a single-sample frame would have said."""
        return _trusted(Telemetry, (self.mcu_us, self.left, self.right, self.flags,
                                    self.last_motor_seq, self.pwm_left, self.pwm_right))

    def samples(self) -> tuple[tuple[int, int, int], ...]:
        """Every sample as (mcu_us, left, right), oldest first, wrapped to uint32 / int32."""
        us, left, right = self.mcu_us, self.left, self.right
        out = [(us, left, right)]
        for dt, dl, dr in self.steps:
            us, left, right = (us - dt) % _U32, _wrap_i32(left - dl), _wrap_i32(right - dr)
            out.append((us, left, right))
        out.reverse()
        return tuple(out)


def _check_int(name: str, value: object, code: str) -> None:
    lo, hi = _RANGES[code]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise ValueError(f"{name}={value} out of range {lo}..{hi}")


Message = (
    HelloRequest
    | Hello
    | MotorCommand
    | Configure
    | Ping
    | Pong
    | ResetCounts
    | ConfigureBatch
    | Ack
    | Telemetry
    | Error
    | TelemetryBatch
)

MESSAGE_CLASSES: dict[MessageType, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        HelloRequest,
        Hello,
        MotorCommand,
        Configure,
        Ping,
        Pong,
        ResetCounts,
        ConfigureBatch,
        Ack,
        Telemetry,
        Error,
        TelemetryBatch,
    )
}
_STRUCTS: dict[MessageType, struct.Struct] = {
    t: struct.Struct("<" + cls.LAYOUT)
    for t, cls in MESSAGE_CLASSES.items()
    if issubclass(cls, _Message)
}
# Fixed payload sizes; TelemetryBatch's size follows from its count byte (payload_size).
PAYLOAD_SIZES: dict[MessageType, int] = {t: s.size for t, s in _STRUCTS.items()}
assert _BATCH_STRUCTS[MAX_BATCH].size <= MAX_PAYLOAD


_FIELD_NAMES = {cls: tuple(f.name for f in fields(cls)) for cls in MESSAGE_CLASSES.values()}


def _trusted(cls: type[Any], values: tuple[Any, ...]) -> Any:
    """A message of values its wire layout already bounds: a struct code's range is exactly
    what ``__post_init__`` checks, so decoding skips it (telemetry arrives at 10-50 Hz)."""
    message = object.__new__(cls)
    message.__dict__.update(zip(_FIELD_NAMES[cls], values, strict=True))
    return message


def payload_size(type_: MessageType, payload: bytes) -> int | None:
    """The payload length a frame of `type_` must have, given its payload (a batch's length
    follows from its count byte); None when no length fits (a count outside 1..MAX_BATCH)."""
    if type_ is not MessageType.TELEMETRY_BATCH:
        return PAYLOAD_SIZES[type_]
    if len(payload) < BATCH_HEAD_SIZE:
        return BATCH_HEAD_SIZE
    n = payload[BATCH_HEAD_SIZE - 1]
    return _BATCH_STRUCTS[n].size if 1 <= n <= MAX_BATCH else None


def unpack(type_: MessageType, payload: bytes) -> Message:
    """Payload bytes -> message; the caller has checked the length with ``payload_size``."""
    if type_ is MessageType.TELEMETRY_BATCH:
        v = _BATCH_STRUCTS[payload[BATCH_HEAD_SIZE - 1]].unpack(payload)
        steps = tuple(zip(v[8::3], v[9::3], v[10::3], strict=True))
        return _trusted(TelemetryBatch, (*v[:7], steps))
    return _trusted(MESSAGE_CLASSES[type_], _STRUCTS[type_].unpack(payload))


def configure_problem(cfg: Configure) -> str | None:
    """Name of the first Configure field outside its valid range (device answers BAD_VALUE)."""
    lo, hi = TELEMETRY_PERIOD_MS_RANGE
    if not lo <= cfg.telemetry_period_ms <= hi:
        return "telemetry_period_ms"
    lo, hi = WATCHDOG_MS_RANGE
    if not lo <= cfg.watchdog_ms <= hi:
        return "watchdog_ms"
    return None


def configure_batch_problem(cfg: ConfigureBatch) -> str | None:
    """Name of the first ConfigureBatch field outside its valid range (BAD_VALUE)."""
    lo, hi = BATCH_FRAME_PERIOD_MS_RANGE
    if cfg.frame_period_ms != 0 and not lo <= cfg.frame_period_ms <= hi:
        return "frame_period_ms"
    if cfg.lead_ms >= max(cfg.frame_period_ms, 1):
        return "lead_ms"
    return None
