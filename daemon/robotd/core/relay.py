"""The relay of the relay-feedback experiment (pure, no numpy: the controller runs it every
tick of a ``relay`` experiment; its analysis is :mod:`robotd.core.tuning`'s job)."""

from __future__ import annotations


def relay_feedback(
    error: float, previous: float, amplitude: float, hysteresis: float = 0.0, bias: float = 0.0
) -> float:
    """One step of a relay with hysteresis: bias + d when error > eps, bias - d when < -eps.

    Inside the band it keeps its previous output (``previous``; pass ``bias`` at start, which
    then switches on the first error outside the band).
    """
    if error > hysteresis:
        return bias + amplitude
    if error < -hysteresis:
        return bias - amplitude
    return previous
