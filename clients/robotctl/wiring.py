"""What ``robotctl check`` concludes from two spins: pure (observations in, diagnosis out).

One spin drives ONE wheel (as the controller names it, "logical") forward at a low PWM while
the other gets PWM 0. What comes back:

- the encoders: which logical count moved (E) and in which sign (S), under the live config;
- what the user saw (or, in simulation, the true pose): which physical wheel turned (W) and
  which way (D).

From the encoders alone an inverted motor (W = X, D < 0: the count follows the wheel, backwards)
looks exactly like an inverted encoder (D > 0, S < 0), and swapped motors like swapped
encoders; the wrong fix makes the next check pass and leaves the robot driving backwards or
mirrored. So with what the user saw the fix is exact, and without it both candidates are named.

The fix is the set of geometry keys that makes the mapping right, computed from the live values
(``invert_*`` counts for both the motor and the encoder of its side; it is kept as it is):

- motor: the channel that logical X drives turns W with sign D, so
  ``swap_motors' = swap_motors xor (X != W)`` and W's motor sign must be D times X's old one;
- encoder: W's motion shows on logical E with sign S * D, so
  ``swap_encoders' = swap_encoders xor (E != W)`` and W's count sign is E's old one times S * D.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")
WIRING_KEYS = (
    "invert_motor_left", "invert_motor_right", "invert_encoder_left", "invert_encoder_right",
    "swap_motors", "swap_encoders",
)
FAULT_NAMES = {
    "swap_motors": "swapped motors",
    "swap_encoders": "swapped encoders",
    "invert_motor_left": "inverted motor (left)",
    "invert_motor_right": "inverted motor (right)",
    "invert_encoder_left": "inverted encoder (left)",
    "invert_encoder_right": "inverted encoder (right)",
}
_ANSWERS: dict[str, tuple[Side | None, int]] = {
    "left-forward": ("left", 1), "lf": ("left", 1),
    "left-backward": ("left", -1), "lb": ("left", -1),
    "right-forward": ("right", 1), "rf": ("right", 1),
    "right-backward": ("right", -1), "rb": ("right", -1),
    "none": (None, 0), "n": (None, 0),
}
ANSWER_HELP = "left-forward|left-backward|right-forward|right-backward|none (lf, lb, rf, rb, n)"


@dataclass(frozen=True)
class Seen:
    """What turned during a spin: a physical wheel and its direction, or nothing."""

    wheel: Side | None
    direction: int  # +1 forward, -1 backward, 0 nothing turned

    def __str__(self) -> str:
        if self.wheel is None:
            return "none"
        return f"{self.wheel}-{'forward' if self.direction > 0 else 'backward'}"


def parse_answer(text: str) -> Seen | None:
    """A typed answer; ``?`` or empty is "did not see" (None). ValueError names the choices."""
    t = text.strip().lower()
    if t in ("", "?"):
        return None
    if t not in _ANSWERS:
        raise ValueError(f"not an answer: {text!r} (one of {ANSWER_HELP}, or ?)")
    wheel, direction = _ANSWERS[t]
    return Seen(wheel, direction)


def seen_from_truth(
    before: tuple[float, float, float], after: tuple[float, float, float],
    min_turn: float = 0.01,
) -> Seen:
    """Which wheel turned, from the true pose: the robot pivots on the wheel at rest.

    One wheel forward moves the robot forward and turns it away from that wheel (left
    forward: clockwise); backward, the opposite. ``min_turn`` (rad) tells motion from none.
    """
    x0, y0, th0 = before
    x1, y1, th1 = after
    forward = (x1 - x0) * math.cos(th0) + (y1 - y0) * math.sin(th0)
    turn = math.atan2(math.sin(th1 - th0), math.cos(th1 - th0))
    if abs(turn) < min_turn:
        return Seen(None, 0)
    wheel: Side = "left" if (forward > 0) == (turn < 0) else "right"
    return Seen(wheel, 1 if forward > 0 else -1)


@dataclass(frozen=True)
class Spin:
    """One spin of logical wheel ``driven`` at a positive PWM: the count changes it gave."""

    driven: Side
    counts: tuple[int, int]  # (left, right) change under the live config
    seen: Seen | None = None  # None: nobody said


@dataclass
class Diagnosis:
    ok: bool
    faults: list[str] = field(default_factory=list)
    fix: dict[str, bool] = field(default_factory=dict)
    """geometry key -> value to set (only keys that change)."""
    hardware: list[str] = field(default_factory=list)
    """what no config line fixes (a dead encoder, a motor that does not turn)."""
    candidates: list[Diagnosis] = field(default_factory=list)
    """without an answer: the explanations the encoders cannot tell apart."""
    notes: list[str] = field(default_factory=list)
    unconfirmed: bool = False
    """without an answer, nothing found: but which way the wheels turned was not seen, and a
    side whose motor and encoder are both reversed counts the same (it is no OK)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok, "faults": self.faults, "fix": self.fix,
            "fix_lines": fix_lines(self.fix), "hardware": self.hardware,
            "candidates": [c.as_dict() for c in self.candidates], "notes": self.notes,
            "direction_confirmed": not self.unconfirmed,
        }


def fix_lines(fix: Mapping[str, bool]) -> list[str]:
    """The exact lines for the config file."""
    if not fix:
        return []
    return ["[controller.geometry]", *(f"{k} = {'true' if v else 'false'}" for k, v in fix.items())]


def _sign_inverted(geometry: Mapping[str, Any], part: str, side: Side) -> bool:
    """Whether the live config flips this side's motor (part "motor") or count ("encoder")."""
    return bool(geometry.get(f"invert_{side}", False)) != bool(
        geometry.get(f"invert_{part}_{side}", False)
    )


def _moved(counts: tuple[int, int], threshold: float) -> list[tuple[Side, int]]:
    return [(s, 1 if c > 0 else -1) for s, c in zip(SIDES, counts, strict=True)
            if abs(c) >= threshold]


class _Wanted:
    """The wiring keys the answers imply; a key implied two ways is a contradiction."""

    def __init__(self, geometry: Mapping[str, Any]) -> None:
        self.geometry = geometry
        self.values: dict[str, bool] = {}
        self.conflicts: list[str] = []

    def want(self, key: str, value: bool) -> None:
        if self.values.setdefault(key, value) != value:
            self.conflicts.append(key)

    def motor(self, driven: Side, seen_wheel: Side, direction: int) -> None:
        g = self.geometry
        self.want("swap_motors", bool(g.get("swap_motors", False)) != (driven != seen_wheel))
        inverted = _sign_inverted(g, "motor", driven) != (direction < 0)
        self.want(f"invert_motor_{seen_wheel}", inverted != bool(g.get(f"invert_{seen_wheel}")))

    def encoder(self, seen_wheel: Side, direction: int, counted: Side, sign: int) -> None:
        g = self.geometry
        self.want("swap_encoders", bool(g.get("swap_encoders", False)) != (counted != seen_wheel))
        inverted = _sign_inverted(g, "encoder", counted) != (sign != direction)
        self.want(f"invert_encoder_{seen_wheel}", inverted != bool(g.get(f"invert_{seen_wheel}")))

    def diagnosis(self, hardware: list[str], notes: list[str]) -> Diagnosis:
        fix = {k: v for k, v in self.values.items() if bool(self.geometry.get(k, False)) != v}
        fix = {k: fix[k] for k in WIRING_KEYS if k in fix}
        if self.conflicts:
            notes = [*notes, "the two spins disagree about "
                     + ", ".join(sorted(set(self.conflicts)))
                     + ": not one of the usual faults; check the wiring by hand"]
        faults = [FAULT_NAMES[k] for k in fix] + [h.split(":")[0] for h in hardware]
        ok = not fix and not hardware and not self.conflicts and not notes
        return Diagnosis(ok, faults, fix, hardware, notes=notes)


def _explain(spins: list[Spin], seen: list[Seen], geometry: Mapping[str, Any],
             threshold: float) -> Diagnosis:
    """The diagnosis when every spin's turning wheel is known."""
    wanted = _Wanted(geometry)
    hardware: list[str] = []
    notes: list[str] = []
    for spin, what in zip(spins, seen, strict=True):
        moved = _moved(spin.counts, threshold)
        if what.wheel is None:
            if moved:
                notes.append(f"driving {spin.driven}: no wheel was seen turning, yet the "
                             f"encoders counted {spin.counts}: check again")
            else:
                hardware.append(
                    f"motor ({spin.driven}) did not turn: check its driver's wiring and "
                    f"power, or raise --pwm above its dead band"
                )
            continue
        wanted.motor(spin.driven, what.wheel, what.direction)
        if not moved and any(spin.counts):
            # Some counts, under the threshold: the wheel hardly turned (near the motor's
            # dead band). "Dead encoder" had sent users rewiring a good one.
            notes.append(f"driving {spin.driven}: the counts moved only {spin.counts}, "
                         f"fewer than {threshold:g}: too little to judge; raise --pwm or "
                         "--duration")
        elif not moved:
            hardware.append(
                f"dead encoder ({what.wheel}): the {what.wheel} wheel turned and no count "
                f"moved: check its 5 V, GND and A/B wires to the Arduino"
            )
        elif len(moved) == 2:
            notes.append(f"driving {spin.driven}: both encoders counted {spin.counts}: "
                         f"are the wheels on blocks and free?")
        else:
            counted, sign = moved[0]
            wanted.encoder(what.wheel, what.direction, counted, sign)
    return wanted.diagnosis(hardware, notes)


def diagnose(spins: list[Spin], geometry: Mapping[str, Any], threshold: float) -> Diagnosis:
    """The wiring verdict of the spins (one per logical wheel, as run).

    ``threshold``: counts below which an encoder did not move.
    """
    if all(s.seen is not None for s in spins):
        return _explain(spins, [s.seen for s in spins if s.seen is not None], geometry,
                        threshold)
    # Without an answer: either the motors are as configured (the encoders are wrong) or the
    # encoders are (the motors are wrong); a spin that moved no count reads as a dead encoder
    # if the motor turned, or a motor that did not.
    by_motors, by_encoders = [], []
    for s in spins:
        moved = _moved(s.counts, threshold)
        by_motors.append(s.seen or Seen(s.driven, 1))
        if s.seen is not None:
            by_encoders.append(s.seen)
        elif len(moved) == 1:
            by_encoders.append(Seen(moved[0][0], moved[0][1]))
        else:
            by_encoders.append(Seen(None, 0) if not moved else Seen(s.driven, 1))
    a = _explain(spins, by_motors, geometry, threshold)
    b = _explain(spins, by_encoders, geometry, threshold)
    if a.fix == b.fix and a.hardware == b.hardware:
        if a.ok:  # it had said "wiring OK ... forward positive", never having seen forward
            return Diagnosis(False, unconfirmed=True, notes=[
                "each encoder follows its own motor, but which way the wheels turned was not "
                "seen: a wheel whose motor and encoder are both reversed counts the same; "
                "answer the questions (or --answers, or --truth with robotd --sim)"])
        return a
    fault = Diagnosis(False, sorted({*a.faults, *b.faults}), candidates=[a, b])
    fault.notes.append("the encoders cannot tell these apart: say which wheel turned "
                       "(answer the questions, or --answers)")
    return fault
