"""schemas/serial-vectors.json: up to date with its generator, and robotd.protocol passes it all."""

from __future__ import annotations

import importlib.util
import json
import struct
from pathlib import Path
from typing import Any

import pytest

from robotd.protocol import (
    MESSAGE_CLASSES,
    Decoder,
    Frame,
    Message,
    TelemetryBatch,
    decode_frame,
    encode,
)

ROOT = Path(__file__).resolve().parents[2]
VECTORS = json.loads((ROOT / "schemas" / "serial-vectors.json").read_text())
CLASSES = {cls.__name__: cls for cls in MESSAGE_CLASSES.values()}


def _load_generator() -> Any:
    path = ROOT / "schemas" / "gen_vectors.py"
    spec = importlib.util.spec_from_file_location("gen_vectors", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_checked_in_files_equal_generator_output() -> None:
    for path, text in _load_generator().outputs().items():
        assert path.read_text() == text, f"{path} is stale: run python schemas/gen_vectors.py"


def test_generator_check_mode_passes() -> None:
    assert _load_generator().main(["--check"]) == 0


def _message(d: dict[str, Any]) -> Message:
    fields = {k: v for k, v in d.items() if k not in ("type", "type_code", "seq", "samples")}
    if "steps" in fields:
        fields["steps"] = tuple(tuple(step) for step in fields["steps"])
    return CLASSES[d["type"]](**fields)


def _layout_pack(message: dict[str, Any]) -> bytes:
    """The payload from the vectors' own types table and struct (independent of robotd)."""
    entry = next(t for t in VECTORS["types"] if t["name"] == message["type"])
    if entry["payload_size"] is not None:
        return struct.pack(entry["layout"], *(message[name] for name in entry["fields"]))
    head, steps = entry["head"], entry["steps"]
    count = len(message["steps"]) + 1
    head_values = [count if name == "count" else message[name] for name in head["fields"]]
    return struct.pack(head["layout"], *head_values) + b"".join(
        struct.pack(steps["layout"], *step) for step in message["steps"])


def _reference_crc(data: bytes) -> int:
    # Independent of binascii: the CRC-16/CCITT-FALSE definition, bit by bit.
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value_in_vectors() -> None:
    assert VECTORS["crc"]["check"] == 0x29B1 == _reference_crc(b"123456789")


@pytest.mark.parametrize("vector", VECTORS["encode"], ids=lambda v: v["name"])
def test_encode_vector(vector: dict[str, Any]) -> None:
    message = _message(vector["message"])
    wire = bytes.fromhex(vector["wire"])
    assert encode(message, vector["seq"]) == wire
    # Cross-check against the spec's layout table with struct and a bitwise CRC.
    body = bytes((vector["type_code"], vector["seq"])) + _layout_pack(vector["message"])
    assert bytes.fromhex(vector["payload"]) == body[2:]
    assert bytes.fromhex(vector["raw"]) == body + _reference_crc(body).to_bytes(2, "little")
    assert wire.count(0) == 1 and wire[-1] == 0
    assert len(wire) == len(body) + 2 + 2, "COBS adds one byte, plus the delimiter"
    assert len(wire) <= VECTORS["limits"]["max_frame_wire"]
    assert decode_frame(wire[:-1]) == Frame(vector["seq"], message)


BATCH_VECTORS = [v for v in VECTORS["encode"] if v["message"]["type"] == "TelemetryBatch"]


@pytest.mark.parametrize("vector", BATCH_VECTORS, ids=lambda v: v["name"])
def test_batch_vector_samples(vector: dict[str, Any]) -> None:
    decoded = decode_frame(bytes.fromhex(vector["wire"])[:-1]).message
    assert isinstance(decoded, TelemetryBatch)
    assert [list(s) for s in decoded.samples()] == vector["samples"]
    # The newest sample is the head, and the head reads as a Telemetry of it.
    assert vector["samples"][-1] == [decoded.mcu_us, decoded.left, decoded.right]
    assert decoded.newest().mcu_us == decoded.mcu_us
    entry = next(t for t in VECTORS["types"] if t["name"] == "TelemetryBatch")
    n = len(vector["samples"])
    assert entry["count_range"][0] <= n <= entry["count_range"][1]
    assert len(vector["payload"]) // 2 == entry["head"]["size"] + entry["steps"]["size"] * (n - 1)


def test_batch_vectors_cover_one_two_and_the_most_samples() -> None:
    counts = {len(v["samples"]) for v in BATCH_VECTORS}
    assert {1, 2, VECTORS["limits"]["max_batch"]} <= counts
    decode_names = {v["name"] for v in VECTORS["decode"]}
    assert {"telemetry_batch_count_zero", "telemetry_batch_count_nine"} <= decode_names


@pytest.mark.parametrize("vector", VECTORS["decode"], ids=lambda v: v["name"])
def test_decode_vector(vector: dict[str, Any]) -> None:
    chunks = [bytes.fromhex(c) for c in vector["chunks"]]
    expected = [Frame(f["seq"], _message(f)) for f in vector["frames"]]
    decoder = Decoder()
    got = [f for c in chunks for f in decoder.feed(c)]
    assert got == expected
    assert decoder.stats.as_dict() == vector["stats"]
    for frame, want in zip(got, vector["frames"], strict=True):
        if isinstance(frame.message, TelemetryBatch):
            assert [list(s) for s in frame.message.samples()] == want["samples"]
    # The outcome does not depend on chunking: one byte at a time gives the same.
    bytewise = Decoder()
    assert [f for b in b"".join(chunks) for f in bytewise.feed(bytes([b]))] == expected
    assert bytewise.stats.as_dict() == vector["stats"]


def test_every_type_has_an_encode_vector() -> None:
    assert {v["message"]["type"] for v in VECTORS["encode"]} == set(CLASSES)


@pytest.mark.parametrize("case", VECTORS["cobs"], ids=lambda c: c["data"][:8] or "empty")
def test_cobs_vectors(case: dict[str, str]) -> None:
    from robotd.protocol import cobs_decode, cobs_encode

    assert cobs_encode(bytes.fromhex(case["data"])).hex() == case["encoded"]
    assert cobs_decode(bytes.fromhex(case["encoded"])).hex() == case["data"]
