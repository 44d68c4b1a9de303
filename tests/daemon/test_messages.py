"""Bus payload models: strict inputs, clear errors naming the field, bounded sizes, schemas."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotd.contract import json_schemas
from robotd.messages import (
    MAX_PAYLOAD_BYTES,
    CmdVel,
    Goal,
    PayloadError,
    parse_input,
)


def test_cmd_vel_ok() -> None:
    assert parse_input(CmdVel, b'{"linear": 0.2, "angular": -1}') == CmdVel(
        linear=0.2, angular=-1.0
    )


def test_goal_theta_optional() -> None:
    assert parse_input(Goal, b'{"x": 1, "y": 2}').theta is None
    assert parse_input(Goal, b'{"x": 1, "y": 2, "theta": 0.5}').theta == 0.5


@pytest.mark.parametrize(
    ("raw", "expected"),
    [
        (b"", "empty payload"),
        (b"   ", "empty payload"),
        (b"{not json", "Invalid JSON"),
        (b"\xff\xfe", "Invalid JSON"),
        (b"[0.1, 0.2]", "object"),
        (b'{"linear": 0.1}', "angular: Field required"),
        (b'{"linear": "fast", "angular": 0}', "linear: Input should be a valid number"),
        (b'{"linear": true, "angular": 0}', "linear: Input should be a valid number"),
        (b'{"linear": NaN, "angular": 0}', "linear: Input should be a finite number"),
        (b'{"linear": 0, "angular": Infinity}', "angular: Input should be a finite number"),
        (b'{"linear": 0, "angular": -Infinity}', "angular: Input should be a finite number"),
        (b'{"linear": 1e400, "angular": 0}', "linear: Input should be a finite number"),
        (b'{"linear": 0, "angular": 0, "boost": 1}', "boost: unknown key"),
    ],
)
def test_cmd_vel_rejections_name_the_problem(raw: bytes, expected: str) -> None:
    with pytest.raises(PayloadError, match=expected):
        parse_input(CmdVel, raw)


def test_oversized_rejected_before_parsing() -> None:
    raw = b'{"linear": 0, "angular": 0, "pad": "' + b"x" * MAX_PAYLOAD_BYTES + b'"}'
    with pytest.raises(PayloadError, match="too large"):
        parse_input(CmdVel, raw)


FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_crash(raw: bytes) -> None:
    try:
        msg = parse_input(CmdVel, raw)
    except PayloadError as exc:
        assert str(exc)
    else:
        assert isinstance(msg.linear, float)


@FAST
@given(st.dictionaries(st.sampled_from(["x", "y", "theta", "z"]), st.floats() | st.text()))
def test_goal_accepts_only_finite_complete_goals(data: dict[str, object]) -> None:
    raw = json.dumps(data).encode()
    try:
        goal = parse_input(Goal, raw)
    except PayloadError:
        return
    assert set(data) <= {"x", "y", "theta"}
    assert {"x", "y"} <= set(data)
    assert all(math.isfinite(v) for v in (goal.x, goal.y))


def test_schemas_cover_every_bus_model() -> None:
    schemas = json_schemas()
    for name in ("CmdVel", "Goal", "Odom", "Wheels", "Status", "Event", "ConfigReply"):
        assert schemas[name]["type"] == "object"
        assert schemas[name]["properties"]
    assert set(schemas["CmdVel"]["required"]) == {"linear", "angular"}
    assert schemas["CmdVel"]["additionalProperties"] is False
    json.dumps(schemas)  # JSON-able
