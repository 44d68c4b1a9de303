"""firmware/robot_base/protocol.h and robotd.protocol agree on every number of the protocol."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from robotd import protocol as p
from robotd.protocol.messages import BATCH_HEAD_SIZE, BATCH_STEP_SIZE

HEADER = (Path(__file__).resolve().parents[2] / "firmware/robot_base/protocol.h").read_text()
PROTOCOL_C = (Path(__file__).resolve().parents[2] / "firmware/robot_base/protocol.c").read_text()


def _c_value(name: str) -> int:
    """Value of a #define or enum member ``name`` in protocol.h (plain ints and 1u << n)."""
    m = re.search(rf"\b{name}\b\s*(?:=\s*)?([^,\n/]+)", HEADER)
    assert m is not None, f"{name} not found in protocol.h"
    text = m.group(1).strip().rstrip(",")
    shift = re.fullmatch(r"1u\s*<<\s*(\d+)", text)
    return 1 << int(shift.group(1)) if shift else int(text, 0)


@pytest.mark.parametrize(
    ("c_name", "value"),
    [
        ("RB_PROTOCOL_VERSION", p.PROTOCOL_VERSION),
        ("RB_MAX_PAYLOAD", p.MAX_PAYLOAD),
        ("RB_TELEMETRY_PERIOD_MIN", p.TELEMETRY_PERIOD_MS_RANGE[0]),
        ("RB_TELEMETRY_PERIOD_MAX", p.TELEMETRY_PERIOD_MS_RANGE[1]),
        ("RB_WATCHDOG_MIN", p.WATCHDOG_MS_RANGE[0]),
        ("RB_WATCHDOG_MAX", p.WATCHDOG_MS_RANGE[1]),
        ("RB_DEFAULT_TELEMETRY_PERIOD", p.DEFAULT_TELEMETRY_PERIOD_MS),
        ("RB_DEFAULT_WATCHDOG", p.DEFAULT_WATCHDOG_MS),
        ("RB_PWM_LIMIT", p.PWM_LIMIT),
        ("RB_BATCH_FRAME_PERIOD_MIN", p.BATCH_FRAME_PERIOD_MS_RANGE[0]),
        ("RB_BATCH_FRAME_PERIOD_MAX", p.BATCH_FRAME_PERIOD_MS_RANGE[1]),
        ("RB_MAX_BATCH", p.MAX_BATCH),
        ("RB_BATCH_HEAD_SIZE", BATCH_HEAD_SIZE),
        ("RB_BATCH_STEP_SIZE", BATCH_STEP_SIZE),
        *((f"RB_{t.name}", int(t)) for t in p.MessageType),
        *((f"RB_FLAG_{f.name}", int(f)) for f in p.TelemetryFlags if f.name != "NONE"),
        *((f"RB_CAP_{c.name}", int(c)) for c in p.Capability if c.name != "NONE"),
        *((f"RB_ERR_{e.name}", int(e)) for e in p.ErrorCode),
    ],
)
def test_header_constant_matches_python(c_name: str, value: int) -> None:
    assert _c_value(c_name) == value


@pytest.mark.parametrize("type_", list(p.PAYLOAD_SIZES), ids=lambda t: t.name)
def test_payload_size_table_matches(type_: p.MessageType) -> None:
    c_name = f"RB_{type_.name}"
    m = re.search(rf"case {c_name}: return (\d+);", PROTOCOL_C)
    assert m is not None, f"{c_name} missing from rb_payload_size"
    assert int(m.group(1)) == p.PAYLOAD_SIZES[type_]


def test_every_type_has_a_payload_size() -> None:
    # Fixed sizes above; TelemetryBatch's follows from its count (host test: the vectors).
    assert set(p.MessageType) - set(p.PAYLOAD_SIZES) == {p.MessageType.TELEMETRY_BATCH}
    assert "case RB_TELEMETRY_BATCH:" in PROTOCOL_C
