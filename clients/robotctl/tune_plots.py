"""The plots of ``robotctl step``/``tune``: a trace and what its analysis found (matplotlib,
imported only when a plot is asked for)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from robotctl.cli import CommandFailed

if TYPE_CHECKING:
    from robotd.tuning_session import RelayTuning, StepResult, UltimateTuning
    from robotd.tuning_trace import Trace


def _figure(rows: int) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.6 * rows), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def _save(fig: Any, path: str | Path) -> None:
    save_figure(fig, path, dpi=110)


def save_figure(fig: Any, path: str | Path, dpi: int) -> None:
    """Write the figure as a PNG, or CommandFailed naming the path (the disk full, the
    directory gone or unwritable since the arguments were checked)."""
    import matplotlib.pyplot as plt

    try:
        fig.tight_layout()
        fig.savefig(path, dpi=dpi, format="png")
    except OSError as exc:
        raise CommandFailed(f"could not write the plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def plot_step(trace: Trace, result: StepResult, path: str | Path) -> None:
    """Speed and PWM of a step, with the four numbers of the course's table marked."""
    t, y, u = trace.arrays()
    m = result.metrics
    fig, (ax, ax_pwm) = _figure(2)
    target = result.target
    ax.step(t, [s.target for s in trace.samples], where="post", color="0.5", label="target")
    ax.plot(t, y, "o-", ms=3, label="measured")
    band = result.settling_band * abs(target)
    ax.axhspan(target - band, target + band, color="g", alpha=0.1, label="settling band")
    if m.overshoot > 0:
        ax.annotate(
            f"overshoot {m.overshoot:.1f} %",
            (m.peak_time, m.peak),
            xytext=(10, -5),
            textcoords="offset points",
        )
    if m.settling_time is not None:
        ax.axvline(m.settling_time, color="g", ls=":", label=f"settled {m.settling_time:.2f} s")
    rise = "-" if m.rise_time is None else f"{m.rise_time:.3f} s"
    ax.set_title(
        f"step {trace.tune.wheel} wheel to {target:g} rad/s: rise {rise}, "
        f"overshoot {m.overshoot:.1f} %, SS error {result.steady_state_error:+.3f} rad/s"
    )
    ax.set_ylabel("wheel speed, rad/s")
    ax.legend(loc="lower right", fontsize=8)
    ax_pwm.step(t, u, where="post", color="C3")
    ax_pwm.set_ylabel("PWM")
    ax_pwm.set_xlabel("time since the step, s")
    _save(fig, path)


def plot_relay(trace: Trace, result: RelayTuning, path: str | Path) -> None:
    t, y, u = trace.arrays()
    fig, (ax, ax_pwm) = _figure(2)
    ax.axhline(trace.tune.target, color="0.5", label="target")
    if trace.tune.hysteresis > 0:
        h = trace.tune.hysteresis
        ax.axhspan(
            trace.tune.target - h, trace.tune.target + h, color="0.8", alpha=0.5, label="hysteresis"
        )
    ax.plot(t, y, "o-", ms=3, label="measured")
    ax.set_ylabel("wheel speed, rad/s")
    ax.set_title(
        f"relay on the {trace.tune.wheel} wheel: K_u = {result.k_u:.1f} PWM/(rad/s), "
        f"P_u = {result.p_u:.3f} s ({result.basis})"
    )
    ax.legend(loc="lower right", fontsize=8)
    ax_pwm.step(t, u, where="post", color="C3", label="PWM")
    if u.size:
        ax_pwm.axhline((u.max() + u.min()) / 2, color="0.5", ls=":", label="bias")
    ax_pwm.set_ylabel("PWM")
    ax_pwm.set_xlabel("time, s")
    ax_pwm.legend(loc="lower right", fontsize=8)
    _save(fig, path)


def plot_ultimate(traces: list[Trace], result: UltimateTuning, path: str | Path) -> None:
    """The last few P-only trials, one row each (the course's "sustained oscillation")."""
    shown = traces[-4:]
    fig, axes = _figure(len(shown))
    ratios = dict(result.trials)
    for ax, tr in zip(axes, shown, strict=True):
        t, y, _ = tr.arrays()
        ax.plot(t, y, "o-", ms=3)
        ax.step(t, [s.target for s in tr.samples], where="post", color="0.5")
        kp = tr.tune.kp or 0.0
        ax.set_ylabel("rad/s")
        ax.set_title(f"Kp = {kp:.1f}: peak ratio {ratios.get(kp, float('nan')):.2f}", fontsize=9)
    axes[0].set_title(
        f"P only, Ti = inf, Td = 0 -> K_cr = {result.k_cr:.1f}, P_cr = {result.p_cr:.3f} s\n"
        + axes[0].get_title(),
        fontsize=9,
    )
    axes[-1].set_xlabel("time since the trial began, s")
    _save(fig, path)

