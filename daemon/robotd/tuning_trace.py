"""A tuning experiment's recording as data (pure: no I/O, no clock).

A :class:`Trace` is what one :class:`~robotd.core.controller.Tune` experiment produced on its
wheel, tick by tick (time since its start, target, measured speed, PWM). It comes either from
the bus (:func:`trace_from_wheels`: the ``robot/<name>/wheels`` messages that ``robotctl``
recorded while the mode was ``tuning``) or from the plant model
(:func:`robotd.tuning_sim.simulate`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from robotd.core.controller import Tune


@dataclass(frozen=True, slots=True)
class Sample:
    """One control tick of the experiment's wheel."""

    t: float
    """s since the experiment's first tick."""
    target: float
    measured: float
    pwm: int
    other_pwm: int = 0
    """PWM of the wheel held at 0 (should stay ~0)."""
    phase: str = ""
    """The controller's phase name (ultimate: ``settle`` then ``trial``), if known."""


@dataclass(frozen=True, slots=True)
class Trace:
    """One experiment: the command that ran it, its samples and how it ended."""

    tune: Tune
    samples: tuple[Sample, ...]
    period: float
    """The control period T, s (to give times in ticks)."""
    end: str = ""
    """``tune_done``, ``tune_aborted: <reason>``, or empty when unknown."""

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """t, measured, pwm as numpy arrays."""
        t = np.array([s.t for s in self.samples], dtype=float)
        y = np.array([s.measured for s in self.samples], dtype=float)
        u = np.array([s.pwm for s in self.samples], dtype=float)
        return t, y, u


# --- from the bus ----------------------------------------------------------------------------


def trace_from_wheels(
    tune: Tune,
    messages: Iterable[Mapping[str, Any]],
    period: float,
    end: str = "",
) -> Trace:
    """A trace from ``wheels`` payloads recorded during the experiment, in arrival order.

    Time comes from the message's ``tune.elapsed`` when the daemon publishes it, else from
    its ``stamp`` (Unix s) relative to the first message. Messages without the wheel's
    fields are skipped; repeated or backward times are dropped (the analysis needs strictly
    increasing t).
    """
    other = "right" if tune.wheel == "left" else "left"
    samples: list[Sample] = []
    t0: float | None = None
    for msg in messages:
        wheel, held = msg.get(tune.wheel), msg.get(other)
        if not isinstance(wheel, Mapping):
            continue
        tune_info = msg.get("tune")
        phase = ""
        if isinstance(tune_info, Mapping) and isinstance(tune_info.get("elapsed"), int | float):
            t = float(tune_info["elapsed"])
            phase = str(tune_info.get("phase", ""))
        elif isinstance(msg.get("stamp"), int | float):
            if t0 is None:
                t0 = float(msg["stamp"])
            t = float(msg["stamp"]) - t0
        else:
            continue
        if samples and t <= samples[-1].t:
            continue
        try:
            samples.append(
                Sample(
                    t,
                    float(wheel["target"]),
                    float(wheel["measured"]),
                    int(wheel["pwm"]),
                    int(held["pwm"]) if isinstance(held, Mapping) else 0,
                    phase,
                )
            )
        except (KeyError, TypeError, ValueError):
            continue
    return Trace(tune, tuple(samples), period, end)


def _need(trace: Trace, experiment: str, minimum: int = 3) -> None:
    if trace.tune.experiment != experiment:
        raise ValueError(
            f"expected a trace of a {experiment!r} experiment, got {trace.tune.experiment!r}"
        )
    if len(trace.samples) < minimum:
        raise ValueError(
            f"{experiment} trace has {len(trace.samples)} samples, need at least {minimum} "
            f"(end: {trace.end or 'unknown'})"
        )
