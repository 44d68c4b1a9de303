"""The check's diagnosis (pure): every single fault and some combinations, simulated by the
controller + plant with the wiring faults, answered by the true pose; the fix is exact."""

from __future__ import annotations

import itertools
import math

import pytest

from robotctl.wiring import SIDES, Seen, Spin, diagnose, parse_answer, seen_from_truth
from robotd.core.controller import Controller, Telemetry, TickInput, Tune
from robotd.core.params import ControllerParams, Geometry
from robotd.sim import Wiring, plant

THRESHOLD = 8.0
KEYS = ("swap_motors", "swap_encoders", "invert_motor_left", "invert_motor_right",
        "invert_encoder_left", "invert_encoder_right")


def spin_on(wiring: Wiring, geometry: Geometry, side: str) -> tuple[Spin, Seen]:
    ctl = Controller(ControllerParams(geometry=geometry))
    pp, state = plant.PlantParams(), plant.PlantState()
    first = None
    for k in range(12):
        counts = wiring.channel_counts(plant.encoder_counts(pp, state))
        cmd = (Tune(side, "spin", 8.0, 60.0, 0.5, 0.0),) if k == 0 else ()  # type: ignore[arg-type]
        out = ctl.tick(TickInput(k * 0.1, Telemetry(k * 100_000, *counts), True, cmd))
        first = first or (out.left.counts, out.right.counts)
        state = plant.step(pp, state, plant.PlantInput(*wiring.wheel_pwm(
            (out.pwm_left, out.pwm_right))), 0.1)
    last = (out.left.counts, out.right.counts)
    seen = seen_from_truth((0.0, 0.0, 0.0), (state.pose.x, state.pose.y, state.pose.theta))
    return Spin(side, (last[0] - first[0], last[1] - first[1])), seen  # type: ignore[arg-type]


def check(wiring: Wiring, geometry: Geometry, answered: bool = True):
    spins = []
    for side in SIDES:
        spin, seen = spin_on(wiring, geometry, side)
        spins.append(Spin(spin.driven, spin.counts, seen if answered else None))
    return diagnose(spins, geometry.model_dump(), THRESHOLD)


@pytest.mark.parametrize(
    "faults",
    [c for n in (1, 2) for c in itertools.combinations(KEYS, n)] + [KEYS],
)
def test_the_fix_of_any_combination_makes_the_next_check_pass(faults: tuple[str, ...]) -> None:
    wiring = Wiring(**dict.fromkeys(faults, True))
    diag = check(wiring, Geometry())
    assert not diag.ok and not diag.candidates
    fixed = Geometry(**diag.fix)
    assert check(wiring, fixed).ok


def test_fix_is_relative_to_the_live_config() -> None:
    # mirrored mounting already configured (invert_left), plus the right encoder reversed
    geometry = Geometry(invert_left=True)
    wiring = Wiring(invert_motor_left=True, invert_encoder_left=True, invert_encoder_right=True)
    diag = check(wiring, geometry)
    assert diag.fix == {"invert_encoder_right": True}
    assert check(wiring, Geometry(invert_left=True, **diag.fix)).ok


def test_without_answers_the_indistinguishable_pairs_are_both_named() -> None:
    diag = check(Wiring(invert_encoder_right=True), Geometry(), answered=False)
    assert [c.fix for c in diag.candidates] == [{"invert_encoder_right": True},
                                                {"invert_motor_right": True}]
    diag = check(Wiring(dead_encoder_left=True), Geometry(), answered=False)
    assert [c.faults for c in diag.candidates] == [["dead encoder (left)"],
                                                   ["motor (left) did not turn"]]
    # Nothing found without an answer is no OK: a side whose motor and encoder are both
    # reversed counts as a good one (it had said "wiring OK ... forward positive")
    for hidden in (Wiring(), Wiring(invert_motor_left=True, invert_encoder_left=True)):
        diag = check(hidden, Geometry(), answered=False)
        assert not diag.ok and diag.unconfirmed and "not seen" in diag.notes[0]
        assert not diag.as_dict()["direction_confirmed"]
    assert not check(Wiring(invert_motor_left=True, invert_encoder_left=True), Geometry()).ok


def test_a_few_counts_under_the_threshold_are_too_little_to_judge_not_a_dead_encoder() -> None:
    """Near the dead band the wheel turned a little, the count moved +5 (under 8): "dead
    encoder ... no count moved" had sent the user rewiring a good encoder."""
    spins = [Spin("left", (5, 0), Seen("left", 1)), Spin("right", (0, 118), Seen("right", 1))]
    diag = diagnose(spins, {}, THRESHOLD)
    assert not diag.ok and diag.hardware == []
    assert "moved only (5, 0), fewer than" in diag.notes[0] and "raise --pwm" in diag.notes[0]


def test_dead_encoder_and_contradictions() -> None:
    diag = check(Wiring(dead_encoder_right=True), Geometry())
    assert diag.faults == ["dead encoder (right)"] and diag.fix == {}
    # the user says nothing turned while the encoder counted: not a fault we can name
    spins = [Spin("left", (120, 0), Seen(None, 0)), Spin("right", (0, 118), Seen("right", 1))]
    diag = diagnose(spins, {}, THRESHOLD)
    assert not diag.ok and "check again" in diag.notes[0]
    # both encoders counting one driven wheel
    spins = [Spin("left", (120, 90), Seen("left", 1)), Spin("right", (0, 118), Seen("right", 1))]
    assert "both encoders counted" in diagnose(spins, {}, THRESHOLD).notes[0]
    # answers that contradict each other
    spins = [Spin("left", (120, 0), Seen("right", 1)), Spin("right", (0, 118), Seen("right", 1))]
    assert "disagree" in diagnose(spins, {}, THRESHOLD).notes[0]


@pytest.mark.parametrize(
    ("after", "seen"),
    [((0.01, 0.0, -0.1), "left-forward"), ((0.01, 0.0, 0.1), "right-forward"),
     ((-0.01, 0.0, 0.1), "left-backward"), ((-0.01, 0.0, -0.1), "right-backward"),
     ((0.0, 0.0, 0.001), "none")],
)
def test_seen_from_truth(after: tuple[float, float, float], seen: str) -> None:
    assert str(seen_from_truth((0.0, 0.0, 0.0), after)) == seen
    # the same relative motion from another heading
    th = 2.0
    x, y, t = after
    rotated = (x * math.cos(th) - y * math.sin(th), x * math.sin(th) + y * math.cos(th), t + th)
    assert str(seen_from_truth((0.0, 0.0, th), rotated)) == seen


def test_answers_parse() -> None:
    assert str(parse_answer(" LF ")) == "left-forward"
    assert parse_answer("?") is None
    with pytest.raises(ValueError, match="not an answer"):
        parse_answer("up")
