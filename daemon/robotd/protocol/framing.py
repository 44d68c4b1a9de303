"""Frames on the wire: COBS(type, seq, payload, crc16-LE) + 0x00. Encoder and sans-I/O decoder."""

from __future__ import annotations

import binascii
from dataclasses import dataclass, field

from .cobs import CobsError, cobs_decode, cobs_encode
from .messages import (
    CRC_SIZE,
    HEADER_SIZE,
    MAX_BATCH,
    MAX_ENCODED,
    MESSAGE_CLASSES,
    MIN_FRAME,
    Message,
    MessageType,
    payload_size,
    unpack,
)

DELIMITER = b"\x00"


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (check 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _check_seq(seq: object) -> None:
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 0xFF:
        raise ValueError(f"seq={seq!r} out of range 0..255")


@dataclass(frozen=True)
class Frame:
    seq: int
    message: Message

    def __post_init__(self) -> None:
        _check_seq(self.seq)


def trusted_frame(seq: int, message: Message) -> Frame:
    """A Frame whose seq is a byte by construction (decoded, or counted modulo 256): built
    without the check, as telemetry and motor frames come every tick."""
    frame = object.__new__(Frame)
    frame.__dict__.update(seq=seq, message=message)
    return frame


_CLASSES = frozenset(MESSAGE_CLASSES.values())
_TYPES = {int(t): t for t in MessageType}


def encode_raw(type_: int, seq: int, payload: bytes) -> bytes:
    """Wire bytes for any type byte and payload (no checks on meaning: for tests and tools)."""
    body = bytes((type_, seq)) + payload
    return cobs_encode(body + crc16(body).to_bytes(2, "little")) + DELIMITER


def encode(message: Message, seq: int) -> bytes:
    """Full wire bytes of one frame: COBS(type, seq, payload, crc16 LE) + b"\\x00"."""
    _check_seq(seq)
    if type(message) not in _CLASSES:
        raise ValueError(f"message of type {type(message).__name__} is not a protocol message")
    return encode_raw(message.TYPE, seq, message.pack())


class FrameError(ValueError):
    """One frame rejected; ``kind`` is the DecoderStats counter it increments.

    ``type_byte`` and ``seq`` are set only when the CRC was good (kinds ``unknown_type`` and a
    wrong payload length for a known type), i.e. when a device may name the rejected frame in an
    Error reply; for a runt (``bad_length`` too, but under 4 bytes) and every other kind they are
    None, because nothing in such a frame can be trusted.
    """

    def __init__(
        self, kind: str, detail: str, type_byte: int | None = None, seq: int | None = None
    ) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.type_byte = type_byte
        self.seq = seq


def decode_frame(encoded: bytes) -> Frame:
    """One frame's bytes (COBS, without the 0x00) -> Frame; raises FrameError naming the fault."""
    if len(encoded) > MAX_ENCODED:
        raise FrameError("oversized", f"{len(encoded)} encoded bytes > {MAX_ENCODED}")
    try:
        raw = cobs_decode(encoded)
    except CobsError as e:
        raise FrameError("bad_cobs", str(e)) from None
    if len(raw) < MIN_FRAME:
        raise FrameError("bad_length", f"{len(raw)} bytes < minimum frame {MIN_FRAME}")
    body, crc = raw[:-CRC_SIZE], int.from_bytes(raw[-CRC_SIZE:], "little")
    if crc16(body) != crc:
        raise FrameError("bad_crc", f"crc {crc:#06x} != computed {crc16(body):#06x}")
    type_byte, seq, payload = body[0], body[1], body[HEADER_SIZE:]
    type_ = _TYPES.get(type_byte)
    if type_ is None:
        raise FrameError("unknown_type", f"type {type_byte:#04x}", type_byte, seq)
    expected = payload_size(type_, payload)
    if len(payload) != expected:
        want = f"a sample count in 1..{MAX_BATCH}" if expected is None else f"{expected} bytes"
        raise FrameError(
            "bad_length", f"{type_.name} payload {len(payload)} bytes, expected {want}",
            type_byte, seq,
        )
    return trusted_frame(seq, unpack(type_, payload))


@dataclass
class DecoderStats:
    """Counters; every input byte is counted in ``bytes``, every frame in exactly one other field
    (``frames`` for good ones, ``empty`` for zero-length ones between two delimiters)."""

    frames: int = 0
    bytes: int = 0
    bad_crc: int = 0
    bad_cobs: int = 0
    bad_length: int = 0
    unknown_type: int = 0
    oversized: int = 0
    empty: int = 0

    @property
    def errors(self) -> int:
        return self.bad_crc + self.bad_cobs + self.bad_length + self.unknown_type + self.oversized

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class Decoder:
    """Sans-I/O frame decoder: ``feed`` any chunks of the byte stream, get the complete good frames.

    Never raises on input. The buffer is bounded: a run of more than MAX_ENCODED bytes without a
    0x00 is dropped and counted once as ``oversized``; decoding resumes after the next 0x00.
    """

    stats: DecoderStats = field(default_factory=DecoderStats)
    last_error: str | None = None  # detail of the most recent rejected frame, for logs
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _discarding: bool = field(default=False, repr=False)

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes += len(data)
        frames: list[Frame] = []
        start = 0
        while start <= len(data):
            end = data.find(0, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) > MAX_ENCODED:
                    self._reject("oversized", f"more than {MAX_ENCODED} bytes without a delimiter")
                    self._buf.clear()
                    self._discarding = True
            if end < 0:
                break
            if self._discarding:
                self._discarding = False
            elif self._buf:
                frame = self._complete(bytes(self._buf))
                if frame is not None:
                    frames.append(frame)
                self._buf.clear()
            else:
                self.stats.empty += 1
            start = end + 1
        return frames

    def _complete(self, encoded: bytes) -> Frame | None:
        try:
            frame = decode_frame(encoded)
        except FrameError as e:
            self._reject(e.kind, str(e))
            return None
        self.stats.frames += 1
        return frame

    def _reject(self, kind: str, detail: str) -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        self.last_error = detail
