#!/usr/bin/env python3
"""Generate the serial protocol test vectors: serial-vectors.json and firmware/tests/vectors.h.

The decode cases state their expected outcome here, by hand (that is the point of a vector); the
generator checks the Python implementation agrees before writing anything, so a checked-in vector
file is always both the spec's intent and what robotd.protocol does.

    python schemas/gen_vectors.py           # rewrite both files
    python schemas/gen_vectors.py --check   # exit 1 if either file is out of date
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from robotd.protocol import (
    MAX_BATCH,
    MAX_ENCODED,
    MAX_FRAME,
    MAX_PAYLOAD,
    MESSAGE_CLASSES,
    PAYLOAD_SIZES,
    PROTOCOL_VERSION,
    Ack,
    Capability,
    Configure,
    ConfigureBatch,
    Decoder,
    DecoderStats,
    Error,
    ErrorCode,
    Frame,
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
    cobs_encode,
    crc16,
    encode,
    encode_raw,
)
from robotd.protocol.messages import (
    BATCH_HEAD_LAYOUT,
    BATCH_HEAD_SIZE,
    BATCH_STEP_LAYOUT,
    BATCH_STEP_SIZE,
    MIN_FRAME,
)

ROOT = Path(__file__).resolve().parent.parent
JSON_PATH = ROOT / "schemas" / "serial-vectors.json"
HEADER_PATH = ROOT / "firmware" / "tests" / "vectors.h"

F = TelemetryFlags
HELLO_V1 = Hello(
    protocol_version=PROTOCOL_VERSION,
    fw_major=1,
    fw_minor=0,
    fw_patch=0,
    capabilities=int(
        Capability.ENCODER_QUADRATURE
        | Capability.ENCODER_BOTH_EDGES
        | Capability.RESET_COUNTS
        | Capability.CONFIGURE
    ),
    telemetry_period_ms=20,
    watchdog_ms=300,
)


def _ping_with_zero_crc_byte() -> int:
    """A Ping token whose frame CRC has a 0x00 byte: checks COBS also stuffs the CRC."""
    token = 0
    while True:
        body = bytes((MessageType.PING, 10)) + token.to_bytes(4, "little")
        if 0 in crc16(body).to_bytes(2, "little"):
            return token
        token += 1


ENCODE_CASES: list[tuple[str, Message, int]] = [
    ("hello_request", HelloRequest(PROTOCOL_VERSION), 0),
    ("hello_request_future_version", HelloRequest(255), 1),
    ("hello", HELLO_V1, 0),
    ("hello_max_fields", Hello(255, 255, 255, 255, 0xFFFF, 0xFFFF, 0xFFFF), 255),
    ("motor_zero", MotorCommand(0, 0), 0),
    ("motor_pwm_limits", MotorCommand(255, -255), 1),
    ("motor_int16_limits_seq255", MotorCommand(-32768, 32767), 255),
    ("motor_beyond_pwm_clamped_by_firmware", MotorCommand(300, -1000), 2),
    ("motor_minus_one", MotorCommand(-1, 1), 3),
    ("configure_defaults", Configure(20, 300), 4),
    ("configure_wire_extremes_device_rejects", Configure(0, 0xFFFF), 5),
    ("ping_zero", Ping(0), 6),
    ("ping_max", Ping(0xFFFFFFFF), 7),
    ("ping_pattern", Ping(0x12345678), 8),
    ("ping_crc_has_zero_byte", Ping(_ping_with_zero_crc_byte()), 10),
    ("pong", Pong(0xDEADBEEF), 9),
    ("reset_counts", ResetCounts(), 11),
    ("ack_configure", Ack(int(MessageType.CONFIGURE), 4), 12),
    ("telemetry_boot", Telemetry(0, 0, 0, int(F.JUST_BOOTED), 0, 0, 0), 0),
    (
        "telemetry_extremes_seq255",
        Telemetry(
            0xFFFFFFFF,
            2**31 - 1,
            -(2**31),
            int(F.WATCHDOG_TRIPPED | F.PWM_CLAMPED),
            255,
            255,
            -255,
        ),
        255,
    ),
    ("telemetry_counts_wrapped", Telemetry(1, -(2**31), 2**31 - 1, 0, 254, -255, 255), 0),
    ("telemetry_typical", Telemetry(1_234_567, 4096, -17, 0, 41, 120, -80), 42),
    ("telemetry_all_flags", Telemetry(20000, -1, 1, 0xFFFF, 7, -1, 1), 128),
    ("error_unknown_type", Error(0x7F, 9, int(ErrorCode.UNKNOWN_TYPE)), 13),
    ("error_bad_value", Error(int(MessageType.CONFIGURE), 5, int(ErrorCode.BAD_VALUE)), 14),
    ("error_bad_length", Error(int(MessageType.MOTOR_COMMAND), 6, int(ErrorCode.BAD_LENGTH)), 15),
    (
        "error_version_mismatch",
        Error(int(MessageType.HELLO_REQUEST), 1, int(ErrorCode.VERSION_MISMATCH)),
        16,
    ),
    ("configure_batch_robotd", ConfigureBatch(100, 10), 17),
    ("configure_batch_off", ConfigureBatch(0, 0), 18),
    ("configure_batch_wire_extremes_device_rejects", ConfigureBatch(0xFFFF, 0xFFFF), 19),
    ("ack_configure_batch", Ack(int(MessageType.CONFIGURE_BATCH), 17), 20),
    (
        "error_bad_value_configure_batch",
        Error(int(MessageType.CONFIGURE_BATCH), 19, int(ErrorCode.BAD_VALUE)),
        21,
    ),
]

Sample = tuple[int, int, int]  # (mcu_us, left, right) as on the wire: uint32, int32, int32
# (name, samples oldest first, (flags, last_motor_seq, pwm_left, pwm_right) at the newest, seq).
# The samples are stated by hand; the generator derives the steps by differencing them (what a
# device does: TelemetryBatch.from_samples) and checks that TelemetryBatch.samples() rebuilds
# them (what a host does).
BatchCase = tuple[str, list[Sample], tuple[int, int, int, int], int]
BATCH_CASES: list[BatchCase] = [
    ("telemetry_batch_one_sample", [(90_000, 120, -118)], (0, 3, 150, 150), 30),
    (
        "telemetry_batch_two_samples_time_and_counts_wrap",
        [(2**32 - 19_900, 7, 2**31 - 3), (100, 10, -(2**31) + 2)],
        (int(F.PWM_CLAMPED), 9, 60, -60),
        31,
    ),
    (
        "telemetry_batch_eight_samples_step_extremes",
        [
            (4294839416, 2147483500, -2147483550),
            (4294851761, -2147451029, 2147450978),  # 12345 us, +32767 / -32768 counts before
            (4294871760, -2147451028, 2147450977),
            (4294891760, -2147451033, 2147450982),
            (4294891761, -2147451033, 2147450982),  # 1 us after the sample before it
            (4294957296, 2147483495, -2147483547),  # 65535 us, -32768 / +32767 counts after
            (10_000, 2147483522, -2147483573),
            (30_000, 2147483548, -2147483598),
        ],
        (int(F.JUST_BOOTED | F.RX_ERROR), 255, -255, 255),
        32,
    ),
]


def batch_of(samples: list[Sample], status: tuple[int, int, int, int]) -> TelemetryBatch:
    """The TelemetryBatch a device sends for these samples (oldest first)."""
    batch = TelemetryBatch.from_samples(samples, *status)  # each step checked for its u16/i16
    if list(batch.samples()) != samples:
        raise SystemExit(f"TelemetryBatch.samples() {batch.samples()} != {samples}")
    return batch


ENCODE_CASES += [(name, batch_of(samples, status), seq)
                 for name, samples, status, seq in BATCH_CASES]


def _w(message: Message, seq: int) -> bytes:
    return encode(message, seq)


MC = MotorCommand(100, -100)
MC_WIRE = _w(MC, 1)
TEL = Telemetry(5000, 10, -10, 0, 1, 100, -100)
TEL_WIRE = _w(TEL, 7)
PING_WIRE = _w(Ping(42), 2)
BATCH = batch_of([(60_000, 100, 98), (80_000, 126, 123), (90_000, 139, 135)], (0, 5, 150, 150))
BATCH_WIRE = _w(BATCH, 11)
BATCH8 = batch_of([(k * 20_000, 26 * k, -25 * k) for k in range(MAX_BATCH)], (0, 6, 200, -200))


def _flip(wire: bytes, index: int) -> bytes:
    """Flip bit 0 of byte ``index`` of the raw (decoded) frame, then re-stuff it."""
    raw = bytearray(cobs_decode(wire[:-1]))
    raw[index] ^= 0x01
    return cobs_encode(bytes(raw)) + b"\x00"


def _frames(*items: tuple[Message, int]) -> list[Frame]:
    return [Frame(seq=s, message=m) for m, s in items]


def _batch_payload(count: int, steps: int) -> bytes:
    """A TelemetryBatch payload whose count byte says ``count`` but which has ``steps`` steps."""
    head = bytes(range(1, BATCH_HEAD_SIZE))  # 19 bytes of Telemetry-shaped data
    return head + bytes((count,)) + bytes(range(0x40, 0x40 + BATCH_STEP_SIZE)) * steps


# (name, description, chunks, expected frames, expected non-zero counters besides bytes)
DecodeCase = tuple[str, str, list[bytes], list[Frame], dict[str, int]]
DECODE_CASES: list[DecodeCase] = [
    ("one_frame", "one good frame", [MC_WIRE], _frames((MC, 1)), {"frames": 1}),
    (
        "byte_by_byte",
        "one frame fed one byte at a time",
        [bytes([b]) for b in TEL_WIRE],
        _frames((TEL, 7)),
        {"frames": 1},
    ),
    (
        "three_frames_one_chunk",
        "several frames in one chunk",
        [MC_WIRE + TEL_WIRE + PING_WIRE],
        _frames((MC, 1), (TEL, 7), (Ping(42), 2)),
        {"frames": 3},
    ),
    (
        "split_across_chunks",
        "two frames cut at arbitrary points",
        [MC_WIRE[:3], MC_WIRE[3:] + TEL_WIRE[:10], TEL_WIRE[10:]],
        _frames((MC, 1), (TEL, 7)),
        {"frames": 2},
    ),
    (
        "pending_without_delimiter",
        "a frame without its delimiter yields nothing and counts nothing (yet)",
        [MC_WIRE[:-1]],
        [],
        {},
    ),
    (
        "leading_flush_and_empty_frames",
        "0x00 bytes between frames are empty frames: counted, not errors",
        [b"\x00\x00" + MC_WIRE + b"\x00"],
        _frames((MC, 1)),
        {"frames": 1, "empty": 3},
    ),
    (
        "bad_crc_payload_bit",
        "one payload bit flipped: CRC mismatch",
        [_flip(MC_WIRE, 3)],
        [],
        {"bad_crc": 1},
    ),
    (
        "bad_crc_in_crc_bytes",
        "a CRC byte flipped",
        [_flip(TEL_WIRE, 19 + 2)],
        [],
        {"bad_crc": 1},
    ),
    (
        "bad_crc_then_good",
        "a corrupted frame does not hurt the next",
        [_flip(MC_WIRE, 3) + TEL_WIRE],
        _frames((TEL, 7)),
        {"frames": 1, "bad_crc": 1},
    ),
    (
        "truncated_bad_cobs",
        "frame cut short inside a COBS block: the code byte runs past the end",
        [MC_WIRE[:3] + b"\x00"],
        [],
        {"bad_cobs": 1},
    ),
    (
        "truncated_runt",
        "fewer than 4 decoded bytes (type, seq, crc) cannot be a frame",
        [cobs_encode(b"\x02\x01\x05") + b"\x00"],
        [],
        {"bad_length": 1},
    ),
    (
        "truncated_then_good",
        "sender reset mid-frame (sends 0x00 first on restart): fragment fails CRC, next is good",
        [TEL_WIRE[:9] + b"\x00" + MC_WIRE],
        _frames((MC, 1)),
        {"frames": 1, "bad_crc": 1},
    ),
    (
        "bad_cobs_code_overrun",
        "code byte 0x09 with only 3 bytes after it",
        [b"\x09\x01\x02\x03\x00"],
        [],
        {"bad_cobs": 1},
    ),
    (
        "unknown_type",
        "valid frame of type 0x7F",
        [encode_raw(0x7F, 3, b"\x01\x02")],
        [],
        {"unknown_type": 1},
    ),
    (
        "unknown_type_zero",
        "valid frame of type 0x00",
        [encode_raw(0x00, 0, b"")],
        [],
        {"unknown_type": 1},
    ),
    (
        "unknown_type_max_payload",
        f"unknown type with a {MAX_PAYLOAD}-byte payload: {MAX_ENCODED} encoded bytes, the "
        "largest frame accepted",
        [encode_raw(0x60, 1, bytes(range(1, MAX_PAYLOAD + 1)))],
        [],
        {"unknown_type": 1},
    ),
    (
        "wrong_length_motor_short",
        "MotorCommand with a 3-byte payload",
        [encode_raw(MessageType.MOTOR_COMMAND, 1, b"\x01\x02\x03")],
        [],
        {"bad_length": 1},
    ),
    (
        "wrong_length_reset_counts_long",
        "ResetCounts with a 1-byte payload",
        [encode_raw(MessageType.RESET_COUNTS, 1, b"\x00")],
        [],
        {"bad_length": 1},
    ),
    (
        "wrong_length_telemetry_long",
        "Telemetry with 20 payload bytes",
        [encode_raw(MessageType.TELEMETRY, 1, bytes(20))],
        [],
        {"bad_length": 1},
    ),
    (
        "telemetry_batch_good",
        "a TelemetryBatch of 3 samples",
        [BATCH_WIRE],
        _frames((BATCH, 11)),
        {"frames": 1},
    ),
    (
        "telemetry_batch_of_eight_then_telemetry",
        f"the largest frame a device sends ({len(_w(BATCH8, 12))} bytes on the wire), then more",
        [_w(BATCH8, 12) + TEL_WIRE],
        _frames((BATCH8, 12), (TEL, 7)),
        {"frames": 2},
    ),
    (
        "telemetry_batch_count_zero",
        "count 0: no length fits",
        [encode_raw(MessageType.TELEMETRY_BATCH, 1, _batch_payload(0, 0))],
        [],
        {"bad_length": 1},
    ),
    (
        "telemetry_batch_count_nine",
        f"count {MAX_BATCH + 1} (more than {MAX_BATCH}) with as many steps as fit: no length fits",
        [encode_raw(MessageType.TELEMETRY_BATCH, 1, _batch_payload(MAX_BATCH + 1, MAX_BATCH - 1))],
        [],
        {"bad_length": 1},
    ),
    (
        "telemetry_batch_fewer_steps_than_count",
        "count 3 but only 1 step",
        [encode_raw(MessageType.TELEMETRY_BATCH, 1, _batch_payload(3, 1))],
        [],
        {"bad_length": 1},
    ),
    (
        "telemetry_batch_more_steps_than_count",
        "count 2 but 3 steps",
        [encode_raw(MessageType.TELEMETRY_BATCH, 1, _batch_payload(2, 3))],
        [],
        {"bad_length": 1},
    ),
    (
        "telemetry_batch_shorter_than_head",
        f"a {BATCH_HEAD_SIZE - 1}-byte payload: no count byte",
        [encode_raw(MessageType.TELEMETRY_BATCH, 1, bytes(range(1, BATCH_HEAD_SIZE)))],
        [],
        {"bad_length": 1},
    ),
    (
        "wrong_length_configure_batch_short",
        "ConfigureBatch with a 2-byte payload",
        [encode_raw(MessageType.CONFIGURE_BATCH, 1, b"\x64\x00")],
        [],
        {"bad_length": 1},
    ),
    (
        "oversized_payload",
        f"{MAX_PAYLOAD + 1}-byte payload: {MAX_ENCODED + 1} encoded bytes, more than "
        f"{MAX_ENCODED}",
        [encode_raw(0x60, 1, bytes(range(1, MAX_PAYLOAD + 2)))],
        [],
        {"oversized": 1},
    ),
    (
        "oversized_run_then_good",
        "300 bytes without 0x00 over 3 chunks: dropped, counted once, then resync",
        [b"\x01" * 100, b"\xff" * 100, b"\x55" * 100 + b"\x00" + MC_WIRE],
        _frames((MC, 1)),
        {"frames": 1, "oversized": 1},
    ),
    (
        "garbage_then_good",
        "line noise containing zeros, then a good frame: resync at the first 0x00",
        [bytes.fromhex("ff13370002aa0005deadbeef00") + TEL_WIRE],
        _frames((TEL, 7)),
        {"frames": 1, "bad_cobs": 1, "bad_length": 1, "bad_crc": 1},
    ),
    (
        "garbage_glued_to_frame",
        "noise without a 0x00 glued in front of a frame ruins that frame only",
        [b"\x07\x07" + MC_WIRE + TEL_WIRE],
        _frames((TEL, 7)),
        {"frames": 1, "bad_cobs": 1},
    ),
    (
        "seq_wraps",
        "sequence numbers 254, 255, 0",
        [_w(Ping(1), 254) + _w(Ping(2), 255) + _w(Ping(3), 0)],
        _frames((Ping(1), 254), (Ping(2), 255), (Ping(3), 0)),
        {"frames": 3},
    ),
    (
        "handshake_exchange",
        "device boot Hello, then Ack and first Telemetry",
        [_w(HELLO_V1, 0) + _w(Ack(int(MessageType.CONFIGURE), 0), 1) + TEL_WIRE],
        _frames((HELLO_V1, 0), (Ack(int(MessageType.CONFIGURE), 0), 1), (TEL, 7)),
        {"frames": 3},
    ),
]


def _fields(message: Message) -> dict[str, Any]:
    """The message's fields; a batch's steps as [dt_us, d_left, d_right] lists, newest first."""
    if isinstance(message, TelemetryBatch):
        head = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)
                if f.name != "steps"}
        return {**head, "steps": [list(step) for step in message.steps]}
    return {f.name: int(getattr(message, f.name)) for f in dataclasses.fields(message)}


def _samples(message: Message) -> dict[str, Any]:
    """For a batch: every sample it carries as [mcu_us, left, right], oldest first."""
    if isinstance(message, TelemetryBatch):
        return {"samples": [list(s) for s in message.samples()]}
    return {}


def _frame_json(frame: Frame) -> dict[str, Any]:
    m = frame.message
    return {"type": type(m).__name__, "type_code": int(m.TYPE), "seq": frame.seq, **_fields(m),
            **_samples(m)}


def _type_json(type_: MessageType, cls: type[Message]) -> dict[str, Any]:
    entry: dict[str, Any] = {"name": cls.__name__, "code": int(type_)}
    if cls is not TelemetryBatch:
        fields = [f.name for f in dataclasses.fields(cls)]
        return {**entry, "payload_size": PAYLOAD_SIZES[type_], "layout": "<" + cls.LAYOUT,
                "fields": fields}
    head = [f.name for f in dataclasses.fields(cls) if f.name != "steps"] + ["count"]
    return {
        **entry,
        "payload_size": None,
        "payload_size_rule": "head.size + steps.size * (count - 1), count in count_range",
        "count_range": [1, MAX_BATCH],
        "head": {"size": BATCH_HEAD_SIZE, "layout": "<" + BATCH_HEAD_LAYOUT, "fields": head},
        "steps": {
            "size": BATCH_STEP_SIZE,
            "layout": "<" + BATCH_STEP_LAYOUT,
            "fields": ["dt_us", "d_left", "d_right"],
            "repeat": "count - 1 times, after the head",
            "meaning": "step k (k = 0 .. count - 2): sample k + 1 back is dt_us earlier and its "
                       "counts d_left, d_right less than sample k back (sample 0 back is the "
                       "head's); differences modulo 2^32",
        },
    }


def _expected_stats(chunks: list[bytes], nonzero: dict[str, int]) -> dict[str, int]:
    stats = DecoderStats(bytes=sum(map(len, chunks)), **nonzero).as_dict()
    return stats


def build() -> dict[str, Any]:
    encode_vectors = []
    for name, message, seq in ENCODE_CASES:
        wire = encode(message, seq)
        body = bytes((message.TYPE, seq)) + message.pack()
        encode_vectors.append(
            {
                "name": name,
                "message": {"type": type(message).__name__, **_fields(message)},
                **_samples(message),
                "type_code": int(message.TYPE),
                "seq": seq,
                "payload": message.pack().hex(),
                "crc": crc16(body),
                "raw": (body + crc16(body).to_bytes(2, "little")).hex(),
                "wire": wire.hex(),
            }
        )
    decode_vectors = []
    for name, description, chunks, frames, nonzero in DECODE_CASES:
        decoder = Decoder()
        got = [f for chunk in chunks for f in decoder.feed(chunk)]
        want_stats = _expected_stats(chunks, nonzero)
        if got != frames or decoder.stats.as_dict() != want_stats:
            raise SystemExit(
                f"vector {name!r}: implementation disagrees with the stated outcome:\n"
                f"  frames {got} != {frames}\n  stats {decoder.stats.as_dict()} != {want_stats}"
            )
        decode_vectors.append(
            {
                "name": name,
                "description": description,
                "chunks": [c.hex() for c in chunks],
                "frames": [_frame_json(f) for f in frames],
                "stats": want_stats,
            }
        )
    return {
        "comment": "Generated by schemas/gen_vectors.py; do not edit. Spec: serial-protocol.md.",
        "protocol_version": PROTOCOL_VERSION,
        "crc": {
            "algorithm": "CRC-16/CCITT-FALSE",
            "poly": 0x1021,
            "init": 0xFFFF,
            "check_input_ascii": "123456789",
            "check": crc16(b"123456789"),
        },
        "limits": {
            "max_payload": MAX_PAYLOAD,
            "min_frame_raw": MIN_FRAME,
            "max_frame_raw": MAX_FRAME,
            "max_frame_encoded": MAX_ENCODED,
            "max_frame_wire": MAX_ENCODED + 1,
            "max_batch": MAX_BATCH,
        },
        "types": [_type_json(t, cls) for t, cls in MESSAGE_CLASSES.items()],
        "cobs": [
            {"data": d.hex(), "encoded": cobs_encode(d).hex()}
            for d in (b"", b"\x00", b"\x00\x00", b"\x11\x22\x00\x33", bytes(range(1, 255)))
        ],
        "encode": encode_vectors,
        "decode": decode_vectors,
    }


def render_json(data: dict[str, Any]) -> str:
    return json.dumps(data, indent=1) + "\n"


def _c_bytes(data: bytes) -> str:
    return "{" + ", ".join(f"0x{b:02x}" for b in data) + "}" if data else "{0}"


def _c_fields(values: list[int]) -> str:
    return "{" + ", ".join(f"{v}LL" for v in values) + "}" if values else "{0}"


def render_header(data: dict[str, Any]) -> str:
    """The same vectors as C arrays, for the firmware's host test (no JSON parser in C)."""
    out = [
        "/* Generated by schemas/gen_vectors.py from the same data as serial-vectors.json.",
        " * Do not edit. Included only by firmware/tests/test_protocol.c. */",
        "#ifndef ROBOT_VECTORS_H",
        "#define ROBOT_VECTORS_H",
        "#include <stdint.h>",
        "",
        "/* fields: the message's fields in layout order (a TelemetryBatch's head without count);",
        " * steps: a TelemetryBatch's (dt_us, d_left, d_right), newest first, nsteps = count - 1;",
        " * samples: a TelemetryBatch's (mcu_us, left, right), oldest first. */",
        "typedef struct { uint8_t type; uint8_t seq; uint8_t nfields; int64_t fields[7];",
        f"  uint8_t nsteps; int64_t steps[{MAX_BATCH - 1}][3]; }} vec_frame;",
        "typedef struct { const char *name; vec_frame msg; uint8_t payload_len;",
        "  const uint8_t *wire; uint16_t wire_len;",
        f"  uint8_t nsamples; int64_t samples[{MAX_BATCH}][3]; }} vec_encode;",
        "typedef struct { const char *name; const uint8_t *input; uint16_t input_len;",
        "  const vec_frame *frames; uint8_t nframes; uint32_t stats[8]; } vec_decode;",
        "/* stats: frames, bytes, bad_crc, bad_cobs, bad_length, unknown_type, oversized, empty */",
        "",
    ]

    def triples(rows: list[list[int]]) -> str:
        return "{" + ", ".join(_c_fields(r) for r in rows) + "}" if rows else "{{0}}"

    def frame_init(d: dict[str, Any]) -> str:
        names = [k for k in d if k not in ("type", "type_code", "seq", "steps", "samples")]
        values = _c_fields([d[k] for k in names])
        steps = d.get("steps", [])
        return (f"{{0x{d['type_code']:02x}, {d['seq']}, {len(names)}, {values}, {len(steps)}, "
                f"{triples(steps)}}}")

    for i, v in enumerate(data["encode"]):
        out.append(f"static const uint8_t enc_wire_{i}[] = {_c_bytes(bytes.fromhex(v['wire']))};")
    out.append("static const vec_encode ENCODE_VECTORS[] = {")
    for i, v in enumerate(data["encode"]):
        msg = {"type_code": v["type_code"], "seq": v["seq"], **v["message"]}
        wire_len = len(v["wire"]) // 2
        samples = v.get("samples", [])
        out.append(
            f'  {{"{v["name"]}", {frame_init(msg)}, {len(v["payload"]) // 2}, '
            f"enc_wire_{i}, {wire_len}, {len(samples)}, {triples(samples)}}},"
        )
    out += ["};", f"#define N_ENCODE_VECTORS {len(data['encode'])}", ""]

    stat_order = ["frames", "bytes", "bad_crc", "bad_cobs", "bad_length", "unknown_type",
                  "oversized", "empty"]  # fmt: skip
    for i, v in enumerate(data["decode"]):
        joined = b"".join(bytes.fromhex(c) for c in v["chunks"])
        out.append(f"static const uint8_t dec_input_{i}[] = {_c_bytes(joined)};")
        frames = ", ".join(frame_init(f) for f in v["frames"]) or "{0, 0, 0, {0}, 0, {{0}}}"
        out.append(f"static const vec_frame dec_frames_{i}[] = {{{frames}}};")
    out.append("static const vec_decode DECODE_VECTORS[] = {")
    for i, v in enumerate(data["decode"]):
        n_input = sum(len(c) // 2 for c in v["chunks"])
        stats = ", ".join(str(v["stats"][k]) for k in stat_order)
        out.append(
            f'  {{"{v["name"]}", dec_input_{i}, {n_input}, dec_frames_{i}, '
            f"{len(v['frames'])}, {{{stats}}}}},"
        )
    out += ["};", f"#define N_DECODE_VECTORS {len(data['decode'])}", "", "#endif", ""]
    return "\n".join(out)


def outputs() -> dict[Path, str]:
    data = build()
    return {JSON_PATH: render_json(data), HEADER_PATH: render_header(data)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if files are out of date")
    args = parser.parse_args(argv)
    stale = []
    for path, text in outputs().items():
        current = path.read_text() if path.exists() else None
        if current == text:
            continue
        if args.check:
            stale.append(str(path.relative_to(ROOT)))
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path.relative_to(ROOT)}")
    if stale:
        print("out of date (run python schemas/gen_vectors.py): " + ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
