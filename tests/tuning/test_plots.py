"""The plots robotctl step/tune make, on simulated traces.

``python tests/tuning/test_plots.py`` regenerates the images of docs/tuning.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

from robotctl.tune_plots import plot_relay, plot_step, plot_ultimate
from robotd.core.controller import Tune
from robotd.core.params import ControllerParams
from robotd.tuning_session import (
    relay_result,
    step_result,
    ultimate_search,
    with_gains,
)
from robotd.tuning_sim import simulate

PNG = b"\x89PNG\r\n\x1a\n"


def make_plots(out: Path, prefix: str = "tuning-") -> list[Path]:
    paths = []
    base = ControllerParams()
    step = simulate(Tune("left", "step", 8.0, 255.0, 2.0, 0.0), base).trace
    paths.append(out / f"{prefix}step-default.png")
    plot_step(step, step_result(step), paths[-1])

    relay = simulate(Tune("left", "relay", 8.0, 60.0, 6.0, 0.0, hysteresis=0.3)).trace
    tuned = relay_result(relay)
    paths.append(out / f"{prefix}relay.png")
    plot_relay(relay, tuned, paths[-1])

    for rule in ("zn", "tyreus-luyben"):
        params = with_gains(base, "left", tuned.gains[rule].parallel)
        trace = simulate(Tune("left", "step", 8.0, 255.0, 2.0, 0.0), params).trace
        paths.append(out / f"{prefix}step-{rule}.png")
        plot_step(trace, step_result(trace), paths[-1])

    def trial(kp: float):
        return simulate(Tune("left", "ultimate", 8.0, 255.0, 4.0, 0.0, kp=kp)).trace

    result, traces = ultimate_search(trial, 10.0, 1.1)
    paths.append(out / f"{prefix}ultimate.png")
    plot_ultimate(traces, result, paths[-1])
    return paths


def test_every_plot_is_written(tmp_path: Path) -> None:
    paths = make_plots(tmp_path)
    assert len(paths) == 5
    for p in paths:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/img")
    for p in make_plots(target):
        print(p)
