"""robotctl's reading of the daemon's config reply: any other shape is missing, never a crash."""

from __future__ import annotations

import argparse
import math
import re
from typing import Any

import pytest

from robotctl import cmd_live
from robotctl.cli import CommandFailed
from robotctl.live_config import controller_section, live_geometry, positive_number

ARGS = argparse.Namespace(name="bot")
GEOMETRY = {"radius": 0.033, "track": 0.16, "radius_factor_left": 1.0,
            "radius_factor_right": 1.0, "counts_per_rev_left": 374, "counts_per_rev_right": 374,
            "invert_left": False, "swap_motors": True}


def _replying(monkeypatch: pytest.MonkeyPatch, reply: Any) -> None:
    monkeypatch.setattr(cmd_live, "_query_json", lambda *a, **k: reply)


@pytest.mark.parametrize("reply", [None, [], "x", {}, {"config": []}, {"config": {}},
                                   {"config": {"controller": "x"}},
                                   {"config": {"controller": {"geometry": [1]}}}])
def test_a_reply_of_another_shape_has_no_section(reply: Any) -> None:
    assert controller_section(reply, "geometry") is None


def test_a_section_is_found() -> None:
    assert controller_section({"config": {"controller": {"geometry": GEOMETRY}}},
                              "geometry") == GEOMETRY


@pytest.mark.parametrize("value", [None, True, False, "1", 0, -1.0, math.nan, math.inf, [1]])
def test_only_a_finite_positive_number_counts(value: Any) -> None:
    assert positive_number({"k": value}, "k") is None


def test_a_positive_number_is_a_float() -> None:
    assert positive_number({"k": 374}, "k") == 374.0
    assert positive_number("not a table", "k") is None


def test_live_geometry_gives_the_numbers_and_flags_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    _replying(monkeypatch, {"revision": 3, "config": {"controller": {"geometry": GEOMETRY}}})
    got = live_geometry(None, ARGS, ("radius", "counts_per_rev_left"),
                        ("swap_motors", "swap_encoders"))
    assert got == {"radius": 0.033, "counts_per_rev_left": 374.0, "swap_motors": True,
                   "swap_encoders": False}  # absent: the daemon's default


@pytest.mark.parametrize(("geometry", "named"), [
    ({**GEOMETRY, "radius": None}, "controller.geometry.radius is no positive number"),
    ({k: v for k, v in GEOMETRY.items() if k != "track"},  # calibrate had used 1.0 m
     "controller.geometry.track is no positive number"),
    ({**GEOMETRY, "swap_motors": "false"},  # a string is truthy: it had read as swapped
     "controller.geometry.swap_motors is no true or false"),
])
def test_live_geometry_names_what_is_wrong(monkeypatch: pytest.MonkeyPatch,
                                           geometry: dict[str, Any], named: str) -> None:
    _replying(monkeypatch, {"config": {"controller": {"geometry": geometry}}})
    with pytest.raises(CommandFailed, match=re.escape(named)):
        live_geometry(None, ARGS, ("radius", "track"), ("swap_motors",))


def test_live_geometry_without_a_geometry_or_a_config(monkeypatch: pytest.MonkeyPatch) -> None:
    _replying(monkeypatch, {"config": {"controller": "x"}})
    with pytest.raises(CommandFailed, match=re.escape("has no controller.geometry")):
        live_geometry(None, ARGS, ("radius",))

    def refused(*a: Any, **k: Any) -> Any:
        raise ValueError("denied")

    monkeypatch.setattr(cmd_live, "_query_json", refused)
    with pytest.raises(CommandFailed, match="robotd did not give its config: denied"):
        live_geometry(None, ARGS, ("radius",))


def test_a_tune_reads_counts_per_rev_from_any_reply(monkeypatch: pytest.MonkeyPatch) -> None:
    """A controller that was no table had raised AttributeError from the tune command."""
    from robotctl.tune_experiment import _counts_per_rev

    args = argparse.Namespace(name="bot", wheel="left")
    for reply, expected in (({"config": {"controller": "x"}}, None),
                            ({"config": {"controller": {"geometry": GEOMETRY}}}, 374.0),
                            ({"config": {"controller": {"geometry": {
                                "counts_per_rev_left": True}}}}, None)):
        _replying(monkeypatch, reply)
        assert _counts_per_rev(None, args) == expected
