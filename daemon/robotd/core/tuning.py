"""PID tuning from experiments: the course's Ziegler-Nichols table, relay feedback, step metrics.

Everything here works on recorded data (arrays of time and values) and returns numbers; running
the experiment on the robot is the shell's job.

- :func:`ziegler_nichols`: the course's table (critical gain Kcr, critical period Pcr).
- :func:`tyreus_luyben`: a gentler rule on the same two numbers.
- :func:`relay_feedback` / :func:`relay_analysis`: the Astrom-Hagglund relay experiment,
  which finds Ku and Pu without pushing the loop to the edge of instability by hand.
- :func:`ultimate_gain`: the course's manual experiment (raise Kp until sustained oscillation)
  evaluated on recorded P-only responses.
- :func:`step_metrics`: rise time, overshoot, settling time and steady-state error, the four
  columns of the course's table of gain effects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from robotd.core.relay import relay_feedback as relay_feedback  # part of the tuning API

ControllerType = Literal["P", "PI", "PID"]
ArrayLike = Sequence[float] | npt.NDArray[np.floating]


class ParallelGains(NamedTuple):
    """Gains of the parallel form G = Kp*e + Ki*integral(e) + Kd*de/dt (what PidParams takes)."""

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True, slots=True)
class TuningGains:
    """Gains in the course's standard form Kp*(e + 1/Ti*integral(e) + Td*de/dt)."""

    kp: float
    ti: float
    """Integral time in s; inf = no integral action."""
    td: float
    """Derivative time in s."""
    rule: str = ""

    def parallel(self) -> ParallelGains:
        """Kp, Ki = Kp/Ti (0 when Ti is inf), Kd = Kp*Td."""
        ki = 0.0 if math.isinf(self.ti) else self.kp / self.ti
        return ParallelGains(self.kp, ki, self.kp * self.td)


ZieglerNicholsGains = TuningGains

# The course's table: Kp as a fraction of Kcr, Ti and Td as fractions of Pcr.
_ZN_TABLE: dict[str, tuple[float, float, float]] = {
    "P": (0.5, math.inf, 0.0),
    "PI": (0.45, 1 / 1.2, 0.0),
    "PID": (0.6, 0.5, 0.125),
}
# Tyreus-Luyben: Kp = Ku/3.2 (PI), Ku/2.2 (PID); Ti = 2.2 Pu; Td = Pu/6.3.
_TL_TABLE: dict[str, tuple[float, float, float]] = {
    "PI": (1 / 3.2, 2.2, 0.0),
    "PID": (1 / 2.2, 2.2, 1 / 6.3),
}


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _apply(
    table: dict[str, tuple[float, float, float]],
    rule: str,
    k: float,
    p: float,
    controller: str,
    k_name: str,
    p_name: str,
) -> TuningGains:
    k = _positive(k_name, k)
    p = _positive(p_name, p)
    try:
        fk, fti, ftd = table[controller]
    except KeyError:
        raise ValueError(
            f"controller must be one of {', '.join(table)} for {rule}, got {controller!r}"
        ) from None
    return TuningGains(kp=fk * k, ti=fti * p, td=ftd * p, rule=f"{rule} {controller}")


def ziegler_nichols(k_cr: float, p_cr: float, controller: str = "PID") -> TuningGains:
    """The course's Ziegler-Nichols table from the critical gain and period.

    P: 0.5 Kcr, Ti = inf, Td = 0; PI: 0.45 Kcr, Pcr/1.2, 0; PID: 0.6 Kcr, 0.5 Pcr, 0.125 Pcr.
    """
    return _apply(_ZN_TABLE, "Ziegler-Nichols", k_cr, p_cr, controller, "k_cr", "p_cr")


def tyreus_luyben(k_u: float, p_u: float, controller: str = "PID") -> TuningGains:
    """Tyreus-Luyben: less overshoot, more robustness than Ziegler-Nichols (PI or PID)."""
    return _apply(_TL_TABLE, "Tyreus-Luyben", k_u, p_u, controller, "k_u", "p_u")


# --- relay feedback ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RelayResult:
    """What a relay experiment gives: the ultimate gain and period, and how it was found."""

    ku: float
    """Ultimate gain 4d/(pi*sqrt(a^2 - eps^2)) (= 4d/(pi*a) without hysteresis)."""
    pu: float
    """Ultimate period in s: mean period of the cycles used."""
    amplitude: float
    """a: half the peak-to-peak of the process value, mean over the cycles used."""
    cycles: int
    """Number of full cycles used (the last ones of the record)."""
    period_spread: float
    """(max - min)/mean of the used cycles' periods: near 0 when the oscillation is steady."""
    amplitude_spread: float
    """(max - min)/mean of the used cycles' amplitudes."""

    def ziegler_nichols(self, controller: str = "PID") -> TuningGains:
        return ziegler_nichols(self.ku, self.pu, controller)

    def tyreus_luyben(self, controller: str = "PID") -> TuningGains:
        return tyreus_luyben(self.ku, self.pu, controller)


def _as_arrays(t: ArrayLike, y: ArrayLike, min_len: int = 3) -> tuple[np.ndarray, np.ndarray]:
    ta = np.asarray(t, dtype=float)
    ya = np.asarray(y, dtype=float)
    if ta.ndim != 1 or ya.ndim != 1 or ta.shape != ya.shape:
        raise ValueError(f"t and y must be 1-D and of equal length, got {ta.shape} and {ya.shape}")
    if ta.size < min_len:
        raise ValueError(f"need at least {min_len} samples, got {ta.size}")
    if not (np.all(np.isfinite(ta)) and np.all(np.isfinite(ya))):
        raise ValueError("t and y must be finite (no NaN/inf)")
    if np.any(np.diff(ta) <= 0):
        raise ValueError("t must be strictly increasing")
    return ta, ya


def _up_crossings(t: np.ndarray, y: np.ndarray, level: float) -> np.ndarray:
    """Times where y crosses ``level`` upwards, linearly interpolated between samples."""
    z = y - level
    idx = np.nonzero((z[:-1] < 0) & (z[1:] >= 0))[0]
    frac = -z[idx] / (z[idx + 1] - z[idx])
    return t[idx] + frac * (t[idx + 1] - t[idx])


def _spread(values: np.ndarray) -> float:
    return float((values.max() - values.min()) / values.mean())


def relay_analysis(
    t: ArrayLike,
    y: ArrayLike,
    d: float,
    hysteresis: float = 0.0,
    cycles: int = 4,
    min_cycles: int = 2,
) -> RelayResult:
    """Ku and Pu from a process value recorded under relay feedback (Astrom-Hagglund).

    ``d`` is the relay's amplitude (it switched between bias+d and bias-d), ``hysteresis`` its
    band eps in process-value units. The steady oscillation is taken as the last ``cycles``
    full cycles (fewer if the record has fewer, but at least ``min_cycles``), cut at the
    upward crossings of the signal's mean over those cycles. Raises ValueError when there is
    no oscillation or too few cycles.
    """
    d = _positive("d", d)
    if not (math.isfinite(hysteresis) and hysteresis >= 0):
        raise ValueError(f"hysteresis must be >= 0 and finite, got {hysteresis!r}")
    if min_cycles < 1 or cycles < min_cycles:
        raise ValueError(f"need 1 <= min_cycles <= cycles, got {min_cycles} and {cycles}")
    ta, ya = _as_arrays(t, y)
    if np.ptp(ya) <= 1e-12 * max(1.0, float(np.max(np.abs(ya)))):
        raise ValueError("no oscillation: the process value is constant")

    # Mean of the whole record first, then of the window actually used (the transient at the
    # start moves the overall mean).
    level = float(np.mean(ya))
    for _ in range(3):
        ups = _up_crossings(ta, ya, level)
        if ups.size < min_cycles + 1:
            raise ValueError(
                f"too few oscillation cycles: found {max(ups.size - 1, 0)} full cycles, "
                f"need at least {min_cycles}"
            )
        ups = ups[-(cycles + 1) :]
        window = (ta >= ups[0]) & (ta <= ups[-1])
        new_level = float(np.mean(ya[window]))
        if new_level == level:
            break
        level = new_level

    n = ups.size - 1
    periods = np.diff(ups)
    amps = np.empty(n)
    for k in range(n):
        seg = ya[(ta >= ups[k]) & (ta <= ups[k + 1])]
        amps[k] = np.ptp(seg) / 2.0 if seg.size else 0.0
    a = float(amps.mean())
    if a <= hysteresis or a <= 0:
        raise ValueError(f"no oscillation: amplitude {a!r} is not above the hysteresis")
    ku = 4.0 * d / (math.pi * math.sqrt(a * a - hysteresis * hysteresis))
    return RelayResult(
        ku=ku,
        pu=float(periods.mean()),
        amplitude=a,
        cycles=n,
        period_spread=_spread(periods),
        amplitude_spread=_spread(amps),
    )


# --- the course's manual experiment ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PTrial:
    """One recorded closed-loop response with a P-only controller of gain ``kp``."""

    kp: float
    t: ArrayLike
    y: ArrayLike


@dataclass(frozen=True, slots=True)
class UltimateGain:
    k_cr: float
    """Critical gain: where the peak ratio reaches 1 (interpolated between trials)."""
    p_cr: float
    """Critical period in s: mean peak-to-peak time at the trial closest to k_cr."""
    ratios: tuple[float, ...]
    """Per trial (sorted by kp): mean ratio of successive peak heights; 1 = sustained."""


def _peak_ratio_and_period(trial: PTrial) -> tuple[float, float]:
    ta, ya = _as_arrays(trial.t, trial.y)
    dy = np.diff(ya)
    # extrema: sign changes of the slope (plateaus belong to the side they end on)
    s = np.sign(dy)
    nz = np.nonzero(s)[0]
    if nz.size < 2:
        return 0.0, math.nan
    turns = nz[1:][s[nz[1:]] != s[nz[:-1]]]
    ext_idx = turns  # index of the sample at which the slope changes sign
    if ext_idx.size < 4:
        return 0.0, math.nan  # too few swings: treat as no sustained oscillation
    ext = ya[ext_idx]
    swings = np.abs(np.diff(ext))
    swings = swings[swings > 1e-12 * max(1.0, float(np.max(np.abs(ya))))]
    if swings.size < 3:
        return 0.0, math.nan
    # ratio of successive peak heights per full cycle = swing ratio over two half-cycles
    tail = swings[-min(swings.size, 6) :]
    ratio = float((tail[-1] / tail[0]) ** (2.0 / (tail.size - 1)))
    maxima = ext_idx[s[ext_idx] < 0]  # slope turns negative: a maximum
    period = float(np.mean(np.diff(ta[maxima]))) if maxima.size >= 2 else math.nan
    return ratio, period


def ultimate_gain(trials: Sequence[PTrial], tolerance: float = 0.1) -> UltimateGain:
    """K_cr and P_cr from P-only responses at increasing Kp (the course's steps 1-2).

    Each trial's oscillation is measured by the ratio of successive peak heights (1 =
    sustained, < 1 decaying, > 1 growing). When two trials bracket 1, K_cr and P_cr are
    interpolated between them (log of the ratio linear in Kp); otherwise the trial whose
    ratio is within ``tolerance`` of 1 is taken. Raises ValueError when no trial reaches
    sustained oscillation.
    """
    if not trials:
        raise ValueError("trials is empty")
    if not 0 < tolerance < 1:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance!r}")
    ordered = sorted(trials, key=lambda tr: tr.kp)
    for tr in ordered:
        _positive("kp", tr.kp)
    measured = [_peak_ratio_and_period(tr) for tr in ordered]
    ratios = tuple(r for r, _ in measured)
    valid = [
        (tr.kp, r, p) for tr, (r, p) in zip(ordered, measured, strict=True) if math.isfinite(p)
    ]
    for k, (kp, ratio, period) in enumerate(valid):
        if ratio < 1.0:
            continue
        if k > 0 and ratio > 1.0:
            k0, r0, p0 = valid[k - 1]
            w = -math.log(r0) / (math.log(ratio) - math.log(r0))
            return UltimateGain(k0 + w * (kp - k0), p0 + w * (period - p0), ratios)
        if ratio <= 1 + tolerance:
            return UltimateGain(kp, period, ratios)
        raise ValueError(
            f"oscillation already grows at the lowest Kp ({kp}, peak ratio {ratio:.3f}): "
            "start lower"
        )
    if valid and valid[-1][1] >= 1 - tolerance:
        return UltimateGain(valid[-1][0], valid[-1][2], ratios)
    raise ValueError(
        f"no sustained oscillation in any trial (peak ratios {[round(r, 3) for r in ratios]}); "
        "raise Kp further"
    )


# --- step response -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepMetrics:
    """The columns of the course's table of gain effects, for one step response.

    Times are measured from ``t[0]`` (the step instant); None when never reached. Rise time,
    overshoot and settling are relative to the reference level (by default the response's
    final value, as MATLAB's ``stepinfo``, so that a P-only loop with an offset still has them).
    """

    rise_time: float | None
    """10 % -> 90 % of the step to the reference level (linearly interpolated)."""
    overshoot: float
    """Peak beyond the reference level, in % of the step; 0 when it never passes it."""
    settling_time: float | None
    """Time after which y stays within the band around the reference; None if it never does."""
    steady_state_error: float
    """setpoint - final value (the last sample)."""
    peak: float
    peak_time: float


MIN_SETTLED_SAMPLES = 3
"""A step has settled only if its last this many samples (at least) lie in the band."""


def _first_crossing(t: np.ndarray, yn: np.ndarray, level: float) -> float | None:
    above = np.nonzero(yn >= level)[0]
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(t[0])
    frac = (level - yn[i - 1]) / (yn[i] - yn[i - 1])
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def step_metrics(
    t: ArrayLike,
    y: ArrayLike,
    setpoint: float,
    initial: float = 0.0,
    settling_band: float = 0.02,
    reference: Literal["final", "setpoint"] = "final",
) -> StepMetrics:
    """Rise time (10-90 %), % overshoot, settling time (2 % band by default; 0.05 for 5 %)
    and steady-state error of a step from ``initial`` to ``setpoint`` (either direction).

    ``reference="final"`` measures rise/overshoot/settling against the final value y[-1];
    ``"setpoint"`` against the setpoint (then a response with an offset may never rise).
    """
    ta, ya = _as_arrays(t, y, min_len=2)
    if not (math.isfinite(setpoint) and math.isfinite(initial)):
        raise ValueError("setpoint and initial must be finite")
    if setpoint == initial:
        raise ValueError("setpoint must differ from initial (no step)")
    if not 0 < settling_band < 1:
        raise ValueError(f"settling_band must be in (0, 1), got {settling_band!r}")
    if reference not in ("final", "setpoint"):
        raise ValueError(f"reference must be 'final' or 'setpoint', got {reference!r}")
    final = float(ya[-1])
    level = final if reference == "final" else setpoint
    step = level - initial
    if step == 0 or (step > 0) != (setpoint > initial):
        raise ValueError(
            f"no step response: the final value {final!r} did not move from {initial!r} "
            "towards the setpoint"
        )
    yn = (ya - initial) / step  # 0 -> 1 whatever the step's direction
    t0 = float(ta[0])

    t10, t90 = _first_crossing(ta, yn, 0.1), _first_crossing(ta, yn, 0.9)
    rise = t90 - t10 if t10 is not None and t90 is not None else None

    ipk = int(np.argmax(yn))
    overshoot = max(0.0, float(yn[ipk] - 1.0) * 100.0)

    outside = np.nonzero(np.abs(yn - 1.0) > settling_band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] >= ya.size - MIN_SETTLED_SAMPLES:
        # In the band for fewer samples than that at the end is no settling: a wheel still
        # swinging 4.7-11.9 rad/s had "settled" at 2.0 s as its last sample fell in the band.
        settling = None
    else:
        settling = float(ta[outside[-1] + 1]) - t0

    return StepMetrics(
        rise_time=rise,
        overshoot=overshoot,
        settling_time=settling,
        steady_state_error=float(setpoint - final),
        peak=float(ya[ipk]),
        peak_time=float(ta[ipk]) - t0,
    )
