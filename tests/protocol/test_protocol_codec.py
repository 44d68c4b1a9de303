"""Property and unit tests of the sans-I/O serial protocol."""

from __future__ import annotations

import binascii
import dataclasses
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.protocol import (
    MAX_ENCODED,
    MESSAGE_CLASSES,
    PAYLOAD_SIZES,
    Configure,
    Decoder,
    Frame,
    FrameError,
    Hello,
    HelloRequest,
    Message,
    MessageType,
    MotorCommand,
    Ping,
    ResetCounts,
    Telemetry,
    TelemetryBatch,
    cobs_decode,
    cobs_encode,
    configure_problem,
    crc16,
    decode_frame,
    encode,
    encode_raw,
)
from robotd.protocol.cobs import CobsError
from robotd.protocol.messages import (
    _RANGES,
    BATCH_HEAD_LAYOUT,
    BATCH_STEP_LAYOUT,
    MAX_BATCH,
)

# --- strategies -------------------------------------------------------------------------------


def _ints(layout: str) -> list[st.SearchStrategy[int]]:
    return [st.integers(*_RANGES[code]) for code in layout]


def _message_strategy(cls: type[Message]) -> st.SearchStrategy[Message]:
    if cls is TelemetryBatch:
        steps = st.lists(st.tuples(*_ints(BATCH_STEP_LAYOUT)), max_size=MAX_BATCH - 1)
        return st.builds(TelemetryBatch, *_ints(BATCH_HEAD_LAYOUT[:-1]),
                         steps=steps.map(tuple))
    return st.builds(cls, *_ints(cls.LAYOUT))


messages = st.one_of([_message_strategy(cls) for cls in MESSAGE_CLASSES.values()])
seqs = st.integers(0, 255)


def _chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    edges = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges)]


def _feed_all(decoder: Decoder, chunks: list[bytes]) -> list[Frame]:
    return [frame for chunk in chunks for frame in decoder.feed(chunk)]


# --- CRC and COBS -----------------------------------------------------------------------------


def test_crc_check_value() -> None:
    assert crc16(b"123456789") == 0x29B1


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@given(st.binary(max_size=64))
def test_crc_matches_bitwise_definition(data: bytes) -> None:
    assert crc16(data) == _crc_bitwise(data)


@given(st.binary(max_size=700))
def test_cobs_round_trip_has_no_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize(
    ("data", "encoded"),
    [  # the examples of Cheshire & Baker / Wikipedia
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
    ],
)
def test_cobs_known_examples(data: bytes, encoded: bytes) -> None:
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("bad", [b"\x05\x11\x22", b"\x02\x11\x05", b"\x03\x00\x11"])
def test_cobs_rejects_invalid(bad: bytes) -> None:
    with pytest.raises(CobsError):
        cobs_decode(bad)


# --- messages ---------------------------------------------------------------------------------


def test_payload_sizes() -> None:
    assert PAYLOAD_SIZES == {
        MessageType.HELLO_REQUEST: 1,
        MessageType.MOTOR_COMMAND: 4,
        MessageType.CONFIGURE: 4,
        MessageType.CONFIGURE_BATCH: 4,
        MessageType.PING: 4,
        MessageType.RESET_COUNTS: 0,
        MessageType.HELLO: 10,
        MessageType.TELEMETRY: 19,
        MessageType.ACK: 2,
        MessageType.PONG: 4,
        MessageType.ERROR: 3,
    }


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: MotorCommand(left=-32769, right=0), "left"),
        (lambda: MotorCommand(left=0, right=32768), "right"),
        (lambda: Configure(telemetry_period_ms=-1, watchdog_ms=300), "telemetry_period_ms"),
        (lambda: Ping(token=2**32), "token"),
        (lambda: Telemetry(0, 2**31, 0, 0, 0, 0, 0), "left"),
        (lambda: Telemetry(0, 0, 0, 0, 256, 0, 0), "last_motor_seq"),
        (lambda: HelloRequest(protocol_version=256), "protocol_version"),
        (lambda: MotorCommand(left=1.5, right=0), "left"),  # type: ignore[arg-type]
        (lambda: MotorCommand(left=True, right=0), "left"),
    ],
)
def test_bad_field_raises_value_error_naming_it(make: object, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()  # type: ignore[operator]


@pytest.mark.parametrize("seq", [-1, 256, 1.0, None])
def test_bad_seq_raises(seq: object) -> None:
    with pytest.raises(ValueError, match="seq"):
        encode(ResetCounts(), seq)  # type: ignore[arg-type]


@pytest.mark.parametrize("seq", [-1, 256, True])
def test_frame_rejects_bad_seq(seq: object) -> None:
    with pytest.raises(ValueError, match="seq"):
        Frame(seq, ResetCounts())  # type: ignore[arg-type]


def test_encode_rejects_non_message() -> None:
    with pytest.raises(ValueError, match="not a protocol message"):
        encode("hello", 0)  # type: ignore[arg-type]


def test_configure_problem_names_field() -> None:
    assert configure_problem(Configure(20, 300)) is None
    assert configure_problem(Configure(4, 300)) == "telemetry_period_ms"
    assert configure_problem(Configure(1001, 300)) == "telemetry_period_ms"
    assert configure_problem(Configure(20, 49)) == "watchdog_ms"
    assert configure_problem(Configure(20, 5001)) == "watchdog_ms"
    assert configure_problem(Configure(5, 5000)) is None


def test_messages_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        MotorCommand(1, 2).left = 3  # type: ignore[misc]


# --- round trips and the decoder ---------------------------------------------------------------


@settings(max_examples=300)
@given(
    st.lists(st.tuples(messages, seqs), min_size=1, max_size=6),
    st.lists(st.integers(0, 10_000), max_size=20),
)
def test_any_messages_round_trip_in_any_chunking(
    items: list[tuple[Message, int]], cuts: list[int]
) -> None:
    stream = b"".join(encode(m, s) for m, s in items)
    decoder = Decoder()
    frames = _feed_all(decoder, _chunked(stream, cuts))
    assert frames == [Frame(seq=s, message=m) for m, s in items]
    assert decoder.stats.frames == len(items)
    assert decoder.stats.errors == 0
    assert decoder.stats.bytes == len(stream)


@given(messages, seqs)
def test_encoded_frame_fits_bound(message: Message, seq: int) -> None:
    wire = encode(message, seq)
    assert wire.endswith(b"\x00") and wire.count(0) == 1
    assert len(wire) - 1 <= MAX_ENCODED


def _crc_valid_pieces(data: bytes) -> set[bytes]:
    """Independently of the Decoder: type+seq+payload of every delimited piece of ``data`` that
    COBS-decodes and carries a correct CRC (recomputed with binascii)."""
    valid = set()
    for piece in data.split(b"\x00")[:-1]:  # the last piece has no delimiter yet
        try:
            raw = cobs_decode(piece)
        except CobsError:
            continue
        if len(raw) >= 4 and binascii.crc_hqx(raw[:-2], 0xFFFF) == int.from_bytes(
            raw[-2:], "little"
        ):
            valid.add(raw[:-2])
    return valid


def _flip_bit(wire: bytes, index: int, bit: int) -> bytes:
    b = bytearray(wire)
    b[index % (len(b) - 1)] ^= 1 << bit  # never the delimiter
    return bytes(b)


good_frames = st.builds(encode, messages, seqs)
corrupted_frames = st.builds(_flip_bit, good_frames, st.integers(0, 100), st.integers(0, 7))
streams = st.lists(
    st.one_of(st.binary(max_size=50), good_frames, corrupted_frames), max_size=12
).map(b"".join)


@settings(max_examples=300)
@given(st.one_of(st.binary(max_size=400), streams), st.lists(st.integers(0, 10_000), max_size=10))
def test_any_bytes_never_raise_and_yield_only_crc_valid_frames(
    data: bytes, cuts: list[int]
) -> None:
    decoder = Decoder()
    frames = _feed_all(decoder, _chunked(data, cuts))
    assert decoder.stats.bytes == len(data)
    valid = _crc_valid_pieces(data)
    for frame in frames:
        assert bytes((frame.message.TYPE, frame.seq)) + frame.message.pack() in valid
    s = decoder.stats
    assert s.frames == len(frames)
    assert s.frames + s.errors + s.empty <= data.count(0) + 1


@settings(max_examples=200)
@given(st.binary(max_size=200), messages, seqs, st.lists(st.integers(0, 10_000), max_size=10))
def test_resync_after_garbage(garbage: bytes, message: Message, seq: int, cuts: list[int]) -> None:
    # Whatever came before, one 0x00 and then a good frame always decode.
    stream = garbage + b"\x00" + encode(message, seq)
    frames = _feed_all(Decoder(), _chunked(stream, cuts))
    assert frames[-1] == Frame(seq=seq, message=message)


def test_oversized_run_is_dropped_once_then_resyncs() -> None:
    decoder = Decoder()
    good = encode(MotorCommand(10, -10), 7)
    frames = decoder.feed(b"\x01" * 500) + decoder.feed(b"\x01" * 500 + b"\x00" + good)
    assert frames == [Frame(7, MotorCommand(10, -10))]
    assert decoder.stats.oversized == 1
    assert len(decoder._buf) == 0


def test_frame_exactly_at_bound_is_not_oversized() -> None:
    # MAX_ENCODED bytes decode fine as COBS (a 0xFF-less run): rejected only by CRC, not size.
    decoder = Decoder()
    decoder.feed(bytes([MAX_ENCODED]) + b"\x01" * (MAX_ENCODED - 1) + b"\x00")
    assert decoder.stats.oversized == 0 and decoder.stats.bad_crc == 1
    decoder.feed(bytes([MAX_ENCODED + 1]) + b"\x01" * MAX_ENCODED + b"\x00")
    assert decoder.stats.oversized == 1


def test_error_kinds_are_counted() -> None:
    decoder = Decoder()
    good = bytearray(encode(Ping(0x12345678), 3))
    bad_crc = bytes(good[:3]) + bytes([good[3] ^ 0x01]) + bytes(good[4:])
    decoder.feed(bad_crc)
    decoder.feed(encode_raw(0x7F, 0, b""))
    decoder.feed(encode_raw(MessageType.PING, 0, b"\x01\x02\x03"))
    decoder.feed(b"\x05\x01\x00")  # code byte promises 4 bytes, only 1 follows
    decoder.feed(b"\x02\x01\x00")  # valid COBS, but 1 byte is shorter than any frame
    decoder.feed(b"\x00\x00")
    s = decoder.stats
    assert (s.bad_crc, s.unknown_type, s.bad_length, s.bad_cobs, s.empty) == (1, 1, 2, 1, 2)
    assert s.frames == 0
    assert decoder.last_error is not None and "bad_length" in decoder.last_error


@pytest.mark.parametrize(
    ("encoded", "kind", "rejected"),
    [
        (encode_raw(0x7F, 5, b"")[:-1], "unknown_type", (0x7F, 5)),
        (encode_raw(MessageType.PING, 6, b"\x01")[:-1], "bad_length", (MessageType.PING, 6)),
        (b"\x01", "bad_length", (None, None)),  # runt: decodes to 0 bytes
        (b"\x02\x07", "bad_length", (None, None)),  # runt: 1 byte
        (b"\x05\x01", "bad_cobs", (None, None)),
        (b"\x05\x01\x02\x03\x04", "bad_crc", (None, None)),
        (b"\x01" * (MAX_ENCODED + 1), "oversized", (None, None)),
    ],
)
def test_frame_error_names_rejected_frame_only_when_crc_good(
    encoded: bytes, kind: str, rejected: tuple[int | None, int | None]
) -> None:
    with pytest.raises(FrameError) as info:
        decode_frame(encoded)
    assert info.value.kind == kind
    assert (info.value.type_byte, info.value.seq) == rejected


def test_hello_defaults_to_our_version() -> None:
    assert HelloRequest().protocol_version == 1
    frame = Decoder().feed(encode(Hello(1, 1, 0, 0, 0xF, 20, 300), 0))[0]
    assert frame.message == Hello(1, 1, 0, 0, 15, 20, 300)


@settings(max_examples=200)
@given(st.binary(max_size=200), st.lists(st.tuples(messages, seqs), min_size=2, max_size=4))
def test_garbage_costs_at_most_one_frame(garbage: bytes, items: list[tuple[Message, int]]) -> None:
    # No 0x00 after the garbage: it spoils the first frame at most; the rest all decode.
    frames = Decoder().feed(garbage + b"".join(encode(m, s) for m, s in items))
    expected = [Frame(seq=s, message=m) for m, s in items]
    assert frames[-(len(items) - 1) :] == expected[1:]
