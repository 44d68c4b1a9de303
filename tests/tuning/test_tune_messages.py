"""The robot/<name>/tune payload: validated, errors name the field."""

from __future__ import annotations

import json

import pytest

from robotd.core.controller import Tune
from robotd.messages import PayloadError, tune_command_from_payload

GOOD = {"wheel": "left", "experiment": "relay", "target": 8.0, "amplitude": 60, "duration": 6.0}


def test_good_payload_gives_the_command() -> None:
    tune = tune_command_from_payload(json.dumps(GOOD).encode(), 12.5)
    assert tune == Tune("left", "relay", 8.0, 60.0, 6.0, 12.5)
    ult = {**GOOD, "experiment": "ultimate", "kp": 30}
    assert tune_command_from_payload(json.dumps(ult).encode(), 0.0).kp == 30.0
    rel = {**GOOD, "hysteresis": 0.3, "bias": 110}
    got = tune_command_from_payload(json.dumps(rel).encode(), 0.0)
    assert (got.hysteresis, got.bias) == (0.3, 110.0)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"wheel": "middle"}, "wheel"),
        ({"wheel": None}, "wheel"),
        ({"experiment": "chirp"}, "experiment"),
        ({"target": 0}, "target"),
        ({"target": 1e9}, "target"),
        ({"target": "8"}, "target"),
        ({"amplitude": 0}, "amplitude"),
        ({"amplitude": 256}, "amplitude"),
        ({"duration": -1}, "duration"),
        ({"duration": 3600}, "duration"),
        ({"hysteresis": -0.5}, "hysteresis"),
        ({"experiment": "ultimate"}, "kp"),
        ({"kp": 3.0}, "kp"),
        ({"experiment": "step", "bias": 100}, "bias"),
        ({"speed": 3}, "speed"),
    ],
)
def test_bad_payload_names_the_field(change: dict[str, object], field: str) -> None:
    raw = json.dumps({**GOOD, **change}).encode()
    with pytest.raises(PayloadError, match=field):
        tune_command_from_payload(raw, 0.0)


@pytest.mark.parametrize("missing", sorted(GOOD))
def test_missing_field_named(missing: str) -> None:
    raw = json.dumps({k: v for k, v in GOOD.items() if k != missing}).encode()
    with pytest.raises(PayloadError, match=f"{missing}: Field required"):
        tune_command_from_payload(raw, 0.0)


@pytest.mark.parametrize(
    ("raw", "text"),
    [
        (b"", "empty payload"),
        (b"[1, 2]", "object"),
        (b"{not json", "JSON"),
        (
            b'{"wheel": "left", "experiment": "relay", "target": NaN, "amplitude": 60, '
            b'"duration": 6}',
            "target",
        ),
        (b"x" * 70_000, "too large"),
    ],
)
def test_garbage_is_a_clear_error(raw: bytes, text: str) -> None:
    with pytest.raises(ValueError, match=text):
        tune_command_from_payload(raw, 0.0)
