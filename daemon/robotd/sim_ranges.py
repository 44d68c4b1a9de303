"""The physical range of each setting of the simulated base, in one place.

Shared by the plant's parameters (``MotorParams``, ``EncoderParams``, ``PlantParams``), the
``[simulation]`` settings (``robotd.link_sections.SimSettings``) and ``robotctl sim``, so that a
value one of them takes the others take too, and each error names what the user typed: a
``RangeError`` carries the field, and ``FLAGS`` maps it to ``robotctl sim``'s flag.
Stdlib only, and outside ``robotd.sim``: the settings import it, and the package would bring
the whole simulator into every daemon, a real robot's too.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class Range(NamedTuple):
    low: float
    high: float
    unit: str = ""
    low_open: bool = False  # (low, high] instead of [low, high]
    high_open: bool = False  # [low, high) instead of [low, high]

    def contains(self, value: float) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return (f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}"
                f"{')' if self.high_open else ']'}{unit}")


class RangeError(ValueError):
    """A setting outside its range: ``owner.field`` in the message, ``field`` and ``reason``
    apart for a caller that names it otherwise (``robotctl sim``: its flag)."""

    def __init__(self, owner: str, field: str, reason: str) -> None:
        super().__init__(f"{owner}.{field} {reason}")
        self.owner, self.field, self.reason = owner, field, reason


def check(owner: str, field: str, value: float, where: Range) -> None:
    if not where.contains(value):
        raise RangeError(owner, field, f"must be in {where.text()}, got {value!r}")


# The motor (MotorParams). Beyond these the model is no motor (1e306 overflowed to inf).
TIME_CONSTANT = Range(1e-4, 10.0, "s", low_open=True)
MAX_PWM = Range(1.0, 1e4, low_open=True)
VOLTAGE = Range(0.0, 100.0, "V", low_open=True)  # the rated voltage (the supply: by ratio)
# Supply over rated: below a quarter the deadband's 10 % of duty leaves a base that barely
# moves (--supply 0.001 gave one that never did); above twice, no motor survives long.
SUPPLY_RATIO = Range(0.25, 2.0, "x the rated voltage")
STALL_TORQUE = Range(0.0, 1e3, "N*m", low_open=True)
MAX_NO_LOAD_SPEED = 1000.0  # rad/s at the wheel: no geared robot motor comes near (~9500 rpm)
# The encoder (EncoderParams) and [simulation] encoder_noise.
COUNTS_PER_REV = Range(1.0, 1e6, "counts")
ENCODER_NOISE = Range(0.0, 100.0, "counts")
# The geometry (PlantParams): the controller's own ranges (core/params.py Geometry), which the
# plant takes when [simulation] leaves them unset.
RADIUS = Range(0.0, 1.0, "m", low_open=True)
TRACK = Range(0.0, 5.0, "m", low_open=True)
STEP = Range(1e-5, 0.01, "s", low_open=True)
# [simulation]'s true robot where it differs from the controller's.
TRUE_RADIUS = Range(0.005, 0.5, "m")
TRUE_TRACK = Range(0.02, 2.0, "m")
MOTOR_GAIN_FACTOR = Range(0.5, 2.0, "x the nominal motor")
FRACTION = Range(0.0, 1.0)

FLAGS = {
    "gain": "--gain",
    "time_constant": "--time-constant",
    "deadband": "--deadband",
    "supply_voltage": "--supply",
    "counts_per_rev": "--counts-per-rev",
    "noise_std": "--encoder-noise",
    "radius": "--radius",
    "track": "--track",
}
"""robotctl sim's flag for each plant field it sets."""
