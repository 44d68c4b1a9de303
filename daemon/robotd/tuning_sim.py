"""The offline twin: a tuning experiment on the plant model, in simulated time (pure)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from robotd.core.controller import Controller, Telemetry, TickInput, TickOutput, Tune, TuneAlive
from robotd.core.params import ControllerParams
from robotd.sim import plant
from robotd.tuning_trace import Sample, Trace


@dataclass(frozen=True, slots=True)
class Simulated:
    trace: Trace
    outputs: tuple[TickOutput, ...]
    final: plant.PlantState


def simulate(
    tune: Tune,
    params: ControllerParams | None = None,
    plant_params: plant.PlantParams | None = None,
    extra_ticks: int = 0,
    commands: Mapping[int, Sequence[Any]] | None = None,
) -> Simulated:
    """Run one experiment in simulated time: the controller ticks every ``period``, the plant
    runs one period with the tick's PWM, telemetry is sampled at the tick (ideal encoders
    unless ``plant_params`` adds noise). Deterministic.

    ``commands``: extra commands by tick index (e.g. a Stop at tick 20), to test aborts.
    Its client is there throughout: a keep-alive (``TuneAlive``) comes with every tick after
    the first, as ``robotctl`` sends them while it waits. Runs until the experiment ends
    (+ ``extra_ticks``).
    """
    params = params or ControllerParams()
    pp = plant_params or plant.PlantParams(
        radius=params.geometry.radius, track=params.geometry.track
    )
    ctl = Controller(params)
    state = plant.PlantState()
    period = params.period
    outputs: list[TickOutput] = []
    samples: list[Sample] = []
    end = ""
    limit = math.ceil(tune.duration / period) + 2
    k = 0
    mcu_us = round(period * 1e6)
    tail = 0
    # As in the daemon, the link has been up before the experiment: the wheels' speeds are
    # measured (at rest) when it starts, not from its first sample.
    left, right = plant.encoder_counts(pp, state, 0)
    ctl.tick(TickInput(-period, Telemetry(0, left, right), True, ()))
    while True:
        now = k * period
        left, right = plant.encoder_counts(pp, state, k)
        cmds: tuple[Any, ...] = ((tune,) if k == 0 else (TuneAlive(now),)) + tuple(
            (commands or {}).get(k, ()))
        out = ctl.tick(TickInput(now, Telemetry(mcu_us, left, right), True, cmds))
        outputs.append(out)
        for ev in out.events:
            if ev.kind in ("tune_done", "tune_aborted"):
                end = f"{ev.kind}: {ev.detail}"
        if out.tune is not None:
            w = out.left if tune.wheel == "left" else out.right
            held = out.right if tune.wheel == "left" else out.left
            samples.append(
                Sample(out.tune.elapsed, w.target, w.measured, w.pwm, held.pwm, out.tune.phase)
            )
        elif k > 0:
            tail += 1
        if (k > 0 and out.tune is None and tail > extra_ticks) or k > limit + extra_ticks:
            break
        state = plant.step(pp, state, plant.PlantInput(out.pwm_left, out.pwm_right), period)
        mcu_us = (mcu_us + round(period * 1e6)) % (1 << 32)
        k += 1
    return Simulated(Trace(tune, tuple(samples), period, end), tuple(outputs), state)

