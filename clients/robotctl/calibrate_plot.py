"""The plot of ``robotctl calibrate``: the runs before and after, odometry against truth.

matplotlib is imported here only (``calibrate --plot``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from robotctl.tune_plots import save_figure

if TYPE_CHECKING:
    from robotctl.cmd_calibrate import Run


def _xy(run: Run, topic: str) -> tuple[list[float], list[float]]:
    """The run's path on ``topic`` in the run's start frame (x forward, y left)."""
    from robotd.core.umbmark import in_frame

    origin = run.origins.get(topic)
    msgs = run.paths.get(topic, [])
    pts = [in_frame(origin, (m["x"], m["y"], 0.0)) for m in msgs
           if isinstance(m.get("x"), int | float) and isinstance(m.get("y"), int | float)
           ] if origin is not None else []
    return [p[0] for p in pts], [p[1] for p in pts]


def plot_runs(before: list[Run], after: list[Run], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("before", before)] + ([("after", after)] if after else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 6), squeeze=False)
    for ax, (title, runs) in zip(axes[0], panels, strict=True):
        for run in runs:
            colour = "tab:blue" if run.name.startswith("cw") else "tab:orange"
            ax.plot(*_xy(run, "odom"), color=colour, lw=1, label=f"{run.name} odometry")
            if "sim/truth" in run.origins:
                ax.plot(*_xy(run, "sim/truth"), color=colour, lw=1, ls="--",
                        label=f"{run.name} truth")
            elif run.actual is not None:
                ax.plot(*run.actual, "x", color=colour, label=f"{run.name} measured stop")
        errors = ", ".join(f"{r.name}: {1000 * (r.error[0]**2 + r.error[1]**2) ** 0.5:.1f} mm"
                           for r in runs if r.actual is not None)
        ax.set_title(f"UMBmark {title}\nreturn errors {errors}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x, m (forward from the start)")
        ax.set_ylabel("y, m")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, path, dpi=100)
