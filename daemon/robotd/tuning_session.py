"""Tuning experiments as data: a recorded trace in, gains out (pure: no I/O, no clock).

A :class:`~robotd.tuning_trace.Trace` comes from the bus
(:func:`~robotd.tuning_trace.trace_from_wheels`) or from the plant model
(:func:`~robotd.tuning_sim.simulate`, the offline twin used by the tests and the docs). Then:

- step -> :func:`step_result`: rise time, overshoot, settling time and steady-state error
  (the course's table of gain effects), in seconds and in control ticks;
- relay -> :func:`relay_result`: K_u, P_u (Astrom-Hagglund), then the course's
  Ziegler-Nichols gains and the gentler Tyreus-Luyben gains;
- ultimate -> :func:`ultimate_result` over several P-only trials (the course's experiment:
  K_cr, P_cr, then its Ziegler-Nichols table); :func:`ultimate_search` chooses the trials.

Gains are for the wheel speed loop in PWM per rad/s (Kp), PWM per rad (Ki), PWM*s/rad (Kd);
the wheel's feedforward stays as configured.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robotd.core.params import ControllerParams
from robotd.core.pid import PidParams
from robotd.core.tuning import (
    ParallelGains,
    PTrial,
    RelayResult,
    StepMetrics,
    TuningGains,
    relay_analysis,
    step_metrics,
    tyreus_luyben,
    ultimate_gain,
    ziegler_nichols,
)
from robotd.tuning_model import WheelModel, fit_wheel_model
from robotd.tuning_trace import Trace, _need

RULES = ("zn", "tyreus-luyben")


# --- analyses --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepResult:
    """The four columns of the course's table of gain effects, for one step."""

    target: float
    metrics: StepMetrics
    """Times in s (rise time 10-90 %, settling in the band, overshoot in %)."""
    steady_state_error: float
    """target - mean of the last quarter of the samples, rad/s (the encoder quantises
    a single sample by 2 pi / (C T) rad/s)."""
    period: float
    settling_band: float

    def ticks(self, seconds: float | None) -> float | None:
        return None if seconds is None else seconds / self.period

    def as_dict(self) -> dict[str, Any]:
        m = self.metrics
        return {
            "target": self.target,
            "rise_time_s": m.rise_time,
            "rise_time_ticks": self.ticks(m.rise_time),
            "overshoot_pct": m.overshoot,
            "settling_time_s": m.settling_time,
            "settling_time_ticks": self.ticks(m.settling_time),
            "settling_band": self.settling_band,
            "steady_state_error": self.steady_state_error,
            "peak": m.peak,
            "peak_time_s": m.peak_time,
        }


def step_result(trace: Trace, settling_band: float = 0.05) -> StepResult:
    """Step metrics of a step trace, measured against the target (the loop has an integral)."""
    _need(trace, "step")
    t, y, _ = trace.arrays()
    target = trace.tune.target
    metrics = step_metrics(t, y, target, 0.0, settling_band=settling_band, reference="setpoint")
    tail = y[len(y) - max(1, len(y) // 4) :]
    return StepResult(target, metrics, float(target - tail.mean()), trace.period, settling_band)


@dataclass(frozen=True, slots=True)
class GainSet:
    """Gains from one rule, in both forms."""

    rule: str
    standard: TuningGains
    """Kp, Ti, Td (the course's form)."""

    @property
    def parallel(self) -> ParallelGains:
        return self.standard.parallel()

    def as_dict(self) -> dict[str, Any]:
        g, p = self.standard, self.parallel
        return {
            "rule": self.rule,
            "kp": p.kp,
            "ki": p.ki,
            "kd": p.kd,
            "ti": None if math.isinf(g.ti) else g.ti,
            "td": g.td,
        }


def gain_sets(k_u: float, p_u: float, controller: str = "PI") -> dict[str, GainSet]:
    """The course's Ziegler-Nichols gains and the gentler Tyreus-Luyben ones."""
    return {
        "zn": GainSet("zn", ziegler_nichols(k_u, p_u, controller)),
        "tyreus-luyben": GainSet("tyreus-luyben", tyreus_luyben(k_u, p_u, controller)),
    }


@dataclass(frozen=True, slots=True)
class RelayTuning:
    """A relay experiment's K_u, P_u and gains.

    ``relay`` holds the classical describing-function numbers (K_u = 4d/(pi a), P_u the
    limit cycle's period); ``model`` those of the sampled loop fitted to the same data.
    On a loop whose period is comparable to the motor's time constant (the daemon: 100 ms
    against ~70 ms) the relay can only switch on ticks, so its limit cycle has a whole
    number of ticks and misses the critical period; ``basis`` says which numbers
    ``k_u``/``p_u`` and the gains use ("model" whenever the fit succeeded).
    """

    relay: RelayResult
    d: float
    """Relay amplitude actually applied: half the PWM's peak-to-peak, PWM."""
    model: WheelModel | None
    basis: str
    k_u: float
    p_u: float
    gains: dict[str, GainSet] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        r, m = self.relay, self.model
        return {
            "k_u": self.k_u,
            "p_u": self.p_u,
            "basis": self.basis,
            "describing_function": {
                "k_u": r.ku,
                "p_u": r.pu,
                "d": self.d,
                "a": r.amplitude,
                "cycles": r.cycles,
                "period_spread": r.period_spread,
                "amplitude_spread": r.amplitude_spread,
            },
            "model": None
            if m is None
            else {
                "gain": m.gain,
                "time_constant": m.time_constant,
                "deadband": m.deadband,
                "lag": m.lag,
                "rms": m.rms,
                "k_u": m.k_u,
                "p_u": m.p_u,
            },
            "gains": {k: g.as_dict() for k, g in self.gains.items()},
        }


MIN_RELAY_TICKS = 2.5
"""A relay limit cycle (with hysteresis) of at most this many loop periods is the sampling's,
not the wheel's: no gains from it then."""


def relay_result(
    trace: Trace, controller: str = "PI", cycles: int = 6, use_model: bool = True
) -> RelayTuning:
    """K_u and P_u from a relay trace, then the course's ZN and the Tyreus-Luyben gains.

    Classical: K_u = 4d/(pi*sqrt(a^2 - eps^2)) and the limit cycle's period
    (:func:`~robotd.core.tuning.relay_analysis`). With ``use_model`` (default) the gains use
    the sampled-loop model fitted to the same trace (see :class:`RelayTuning`).
    """
    _need(trace, "relay")
    t, y, u = trace.arrays()
    # d as applied: the PWM is an integer inside bias +- amplitude (and clamped by pwm_max)
    half = len(u) // 2
    d = float(np.ptp(u[half:]) / 2.0) if np.ptp(u[half:]) > 0 else trace.tune.amplitude
    r = relay_analysis(t, y, d, trace.tune.hysteresis, cycles=cycles)
    hysteresis = trace.tune.hysteresis
    if hysteresis > 0 and r.pu <= MIN_RELAY_TICKS * trace.period:
        # The relay switches on ticks: a wheel that crosses the whole band within one cycles
        # at the loop's own shortest period, which says nothing of the wheel. A 20 ms motor
        # at 10 Hz gave a describing-function K_u five times too high (--apply made the loop
        # unstable), and model fits of 10-30 ms motors a gain 6-50x the true one. (Without
        # hysteresis every relay cycles so: the 70 ms motor too, and its fit holds.)
        raise ValueError(
            f"the relay's cycle ({r.pu:.3g} s) is the loop's shortest, "
            f"{r.pu / trace.period:.1f} ticks of {trace.period:g} s, though its band is "
            f"{hysteresis:g} rad/s: this wheel responds faster than the loop can identify, "
            "and gains from it would be unsafe. Tune it at a shorter controller.period, or "
            "set the gains by hand")
    model: WheelModel | None = None
    if use_model:
        try:
            model = fit_wheel_model(trace)
        except ValueError:
            model = None
    if model is not None:
        k_u, p_u, basis = model.k_u, model.p_u, "model"
    else:
        k_u, p_u, basis = r.ku, r.pu, "describing-function"
    return RelayTuning(r, d, model, basis, k_u, p_u, gain_sets(k_u, p_u, controller))


@dataclass(frozen=True, slots=True)
class UltimateTuning:
    k_cr: float
    p_cr: float
    trials: tuple[tuple[float, float], ...]
    """(kp, peak ratio) of each trial, by kp; ratio 1 = sustained oscillation."""
    gains: dict[str, GainSet] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "k_cr": self.k_cr,
            "p_cr": self.p_cr,
            "trials": [{"kp": k, "peak_ratio": r} for k, r in self.trials],
            "gains": {k: g.as_dict() for k, g in self.gains.items()},
        }


def _quantum(y: np.ndarray) -> float:
    """The encoder's speed resolution as seen in the data: the smallest step between
    distinct measured values (2 pi/(C T) for ideal encoders)."""
    steps = np.diff(np.unique(np.round(y, 9)))
    steps = steps[steps > 1e-9]
    return float(steps.min()) if steps.size else 0.0


def encoder_resolution(counts_per_rev: float, period: float) -> float:
    """rad/s of one encoder count per control period: 2 pi / (C T)."""
    return 2.0 * math.pi / (counts_per_rev * period)


def trial_window(
    trace: Trace,
    skip: float = 0.0,
    length: float = 2.0,
    noise: float = 3.0,
    resolution: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The part of a P-only trial that shows the loop's own oscillation: at most ``length``
    s from ``skip`` s after the trial phase began (the target stepped to the experiment's
    target), cut where the PWM reaches the amplitude limit (a growing oscillation is then
    held by saturation and would look sustained), and cut once the swings have decayed into
    the encoder's quantisation (within ``noise`` quanta of the median), which would look
    sustained too. ``resolution``: rad/s per count and period
    (:func:`encoder_resolution`); by default the smallest step seen in the data, which
    only works when the MCU's sample times do not jitter. Returns (t, y), empty when the
    oscillation died out at once.
    """
    t, y, u = trace.arrays()
    # the trial starts where the target reaches the experiment's target (after settling)
    on_target = np.array([s.target == trace.tune.target for s in trace.samples], dtype=bool)
    start = float(t[np.argmax(on_target)]) if on_target.any() else float("inf")
    keep = (t >= start + skip) & (t <= start + skip + length + 1e-9)
    t, y, u = t[keep], y[keep], u[keep]
    saturated = np.nonzero(np.abs(u) >= math.floor(trace.tune.amplitude))[0]
    if saturated.size:
        t, y = t[: saturated[0] + 1], y[: saturated[0] + 1]
    if y.size:
        q = _quantum(trace.arrays()[1]) if resolution is None else resolution
        floor = noise * q
        big = np.nonzero(np.abs(y - np.median(y)) > floor)[0]
        end = min(y.size, int(big[-1]) + 2) if big.size else 0
        t, y = t[:end], y[:end]
    return t, y


def ultimate_result(
    traces: Sequence[Trace],
    controller: str = "PI",
    skip: float = 0.0,
    tolerance: float = 0.25,
    resolution: float | None = None,
) -> UltimateTuning:
    """K_cr, P_cr from P-only trials (the course's steps 1-2) and the course's ZN table.

    Each trial is cut to :func:`trial_window`; a trial whose oscillation died out at once is
    left out of :func:`~robotd.core.tuning.ultimate_gain` and reported with ratio 0. A trial
    whose peak ratio is within ``tolerance`` of 1 counts as sustained (the encoder's
    quantisation blurs the ratio by about that much near K_cr).
    """
    if not traces:
        raise ValueError("no ultimate trials")
    live: list[PTrial] = []
    dead: list[float] = []
    for tr in traces:
        _need(tr, "ultimate")
        if tr.tune.kp is None:
            raise ValueError("an ultimate trace without kp")
        t, y = trial_window(tr, skip, resolution=resolution)
        if t.size < 6:
            dead.append(tr.tune.kp)
        else:
            live.append(PTrial(tr.tune.kp, t, y))
    if not live:
        raise ValueError(
            f"no trial oscillated beyond the encoder's resolution (kp {sorted(dead)}): "
            "raise kp further"
        )
    u = ultimate_gain(live, tolerance)
    kps = sorted(tr.kp for tr in live)
    ratios = sorted([*((k, 0.0) for k in dead), *zip(kps, u.ratios, strict=True)])
    return UltimateTuning(u.k_cr, u.p_cr, tuple(ratios), gain_sets(u.k_cr, u.p_cr, controller))


def ultimate_search(
    run_trial: Callable[[float], Trace],
    kp_start: float,
    factor: float = 1.25,
    kp_max: float = 1000.0,
    controller: str = "PI",
    skip: float = 0.0,
    resolution: float | None = None,
) -> tuple[UltimateTuning, list[Trace]]:
    """Raise Kp geometrically from ``kp_start`` until the oscillation is sustained (the
    course: "increase Kp from 0 to a critical value"), one ``run_trial(kp)`` each.

    Stops at the first trial whose oscillation no longer decays (peak ratio >= 1); raises
    ValueError when ``kp_max`` is passed first.
    """
    if not (math.isfinite(kp_start) and kp_start > 0):
        raise ValueError(f"kp_start must be > 0, got {kp_start!r}")
    if not (math.isfinite(factor) and factor > 1):
        raise ValueError(f"factor must be > 1, got {factor!r}")
    traces: list[Trace] = []
    kp = kp_start
    while kp <= kp_max:
        traces.append(run_trial(kp))
        try:
            result = ultimate_result(traces, controller, skip, resolution=resolution)
        except ValueError as exc:
            if "raise kp further" not in str(exc).lower():
                raise
            kp *= factor
            continue
        if result.trials[-1][1] >= 1.0:
            return result, traces
        kp *= factor
    raise ValueError(f"no sustained oscillation up to kp_max={kp_max}")



def _pid_update(gains: ParallelGains, reference_tau: float | None) -> dict[str, float]:
    update = {"kp": gains.kp, "ki": gains.ki, "kd": gains.kd}
    if reference_tau is not None:
        update["reference_tau"] = reference_tau
    return update


def with_gains(
    params: ControllerParams,
    wheel: str,
    gains: ParallelGains,
    reference_tau: float | None = None,
) -> ControllerParams:
    """``params`` with one wheel's kp, ki, kd (and, if given, the PID's reference-model time
    constant) replaced; feedforward and the rest kept."""
    name = "pid_left" if wheel == "left" else "pid_right"
    pid: PidParams = getattr(params, name)
    new = pid.model_copy(update=_pid_update(gains, reference_tau))
    return params.model_copy(update={name: new})


def config_change(
    wheel: str, gains: ParallelGains, reference_tau: float | None = None
) -> dict[str, Any]:
    """The ``config`` query payload that sets these gains on the daemon."""
    name = "pid_left" if wheel == "left" else "pid_right"
    return {"controller": {name: _pid_update(gains, reference_tau)}}
