"""Wheel PID tuning on the robot: ``robotctl step`` and ``robotctl tune``.

Each experiment is one ``robot/<name>/tune`` message; the daemon's controller runs it on one
wheel (the other is held at 0: the robot pivots on it) and ends it by itself at its duration
or on stop. Meanwhile :mod:`robotctl.tune_experiment` records ``wheels`` (and ``odom`` for the
mode), then this turns the recording into numbers with :mod:`robotd.tuning_session`:

- ``step WHEEL SPEED``: rise time, overshoot, settling time, steady-state error;
- ``tune WHEEL --method relay``: relay feedback -> K_u, P_u -> Ziegler-Nichols and
  Tyreus-Luyben gains, ``--apply`` sets one of them through the ``config`` queryable;
- ``tune WHEEL --method ultimate``: the course's experiment (P only, Kp raised until the
  oscillation is sustained); it drives the loop to the edge of instability, so it runs on the
  simulated base only, unless ``--force``.

Exit codes: 0 done, 1 the experiment or the daemon failed, 2 wrong usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from robotctl.argtypes import at_most, finite, png_path, positive
from robotctl.cli import EXIT_OK, UsageError
from robotctl.session import fail, key, open_session, require_alive
from robotctl.tune_experiment import (
    ExperimentFailed,
    _counts_per_rev,
    _period,
    _status,
    is_simulated,
    run_experiment,
)
from robotctl.tune_plots import plot_relay, plot_step, plot_ultimate
from robotd.contract import MAX_TUNE_DURATION, MAX_TUNE_HYSTERESIS, MAX_TUNE_TARGET

if TYPE_CHECKING:
    from robotd.tuning_trace import Trace

TABLE_OF_EFFECTS = (
    "course's table: raising Kp lowers rise time and SS error, raises overshoot; "
    "Ki removes SS error, raises overshoot and settling; Kd lowers overshoot and settling"
)


def _pwm(text: str) -> float:
    value = positive(text)
    if value > 255:
        raise argparse.ArgumentTypeError(f"PWM amplitude must be <= 255: {text!r}")
    return value


def _speed(text: str) -> float:
    value = finite(text)
    if value == 0 or abs(value) > MAX_TUNE_TARGET:
        raise argparse.ArgumentTypeError(
            f"wheel speed must be non-zero, |v| <= {MAX_TUNE_TARGET:g} rad/s: {text}")
    return value


def _band(text: str) -> float:
    value = positive(text)
    if value >= 1.0:
        raise argparse.ArgumentTypeError(f"the settling band is a fraction in (0, 1): {text!r}")
    return value



# ------------------------------------------------------------------------- output


def _fmt(x: float | None, unit: str = "", digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}{unit}"


def _print_gains(gains: dict[str, Any], chosen: str | None) -> None:
    print(f"  {'rule':<15}{'kp':>9}{'ki':>9}{'kd':>9}{'Ti s':>8}{'Td s':>8}")
    for name, g in gains.items():
        d = g.as_dict()
        mark = "   <- applied" if name == chosen else ""
        print(
            f"  {name:<15}{d['kp']:>9.3f}{d['ki']:>9.3f}{d['kd']:>9.3f}"
            f"{_fmt(d['ti']):>8}{d['td']:>8.3f}{mark}"
        )


def _apply(
    session: Any, args: argparse.Namespace, gains: Any, reference_tau: float | None = None
) -> dict[str, Any]:
    from robotctl.cmd_live import NoAnswer, _query_json
    from robotd.tuning_session import config_change

    change = config_change(args.wheel, gains.parallel, reference_tau)
    try:
        reply = _query_json(session, key(args, "config"), payload=change, timeout=2.0)
    except NoAnswer as exc:  # taken, not refused: a slow daemon may still apply it
        raise ExperimentFailed(f"{exc}: the gains may or may not be applied; `robotctl gains "
                               "get` tells") from None
    except ValueError as exc:
        raise ExperimentFailed(f"gain change refused: {exc}") from None
    return {
        "change": change,
        "revision": reply.get("revision") if isinstance(reply, dict) else None,
    }


# ------------------------------------------------------------------------- commands


def cmd_step(args: argparse.Namespace) -> int:
    from robotd.tuning_session import step_result

    payload = {
        "wheel": args.wheel,
        "experiment": "step",
        "target": args.speed,
        "amplitude": args.amplitude,
        "duration": args.duration,
    }
    with open_session(args) as session:
        require_alive(session, args)
        period = _period(_status(session, args))
        if not args.json:
            print(
                f"step: {args.wheel} wheel to {args.speed:g} rad/s for {args.duration:g} s "
                "(the robot pivots on the other wheel)",
                file=sys.stderr,
            )
        try:
            trace = run_experiment(session, args, payload, period)
            result = step_result(trace, args.band)
        except (ExperimentFailed, ValueError) as exc:
            return fail(str(exc))
    if args.json:
        print(
            json.dumps(
                {
                    "experiment": "step",
                    "wheel": args.wheel,
                    "samples": len(trace.samples),
                    "end": trace.end,
                    "result": result.as_dict(),
                }
            )
        )
        return _plot(args, lambda path: plot_step(trace, result, path))
    m = result.metrics
    print(f"step {args.wheel} 0 -> {args.speed:g} rad/s: {len(trace.samples)} ticks ({trace.end})")
    print(
        f"  rise time           {_fmt(m.rise_time, ' s')} "
        f"({_fmt(result.ticks(m.rise_time), ' ticks', 1)})  10-90 %"
    )
    print(f"  overshoot           {m.overshoot:.1f} %")
    print(
        f"  settling time       {_fmt(m.settling_time, ' s')} "
        f"({_fmt(result.ticks(m.settling_time), ' ticks', 1)})  {args.band:.0%} band"
    )
    print(f"  steady-state error  {result.steady_state_error:+.3f} rad/s")
    print(f"  ({TABLE_OF_EFFECTS})")
    return _plot(args, lambda path: plot_step(trace, result, path))


def cmd_tune(args: argparse.Namespace) -> int:
    if args.method == "relay":
        return _tune_relay(args)
    return _tune_ultimate(args)


def _tune_relay(args: argparse.Namespace) -> int:
    from robotd.tuning_session import relay_result

    payload = {
        "wheel": args.wheel,
        "experiment": "relay",
        "target": args.target,
        "amplitude": args.amplitude,
        "duration": args.duration,
        "hysteresis": args.hysteresis,
    }
    applied, apply_error = None, None
    with open_session(args) as session:
        require_alive(session, args)
        period = _period(_status(session, args))
        if not args.json:
            print(
                f"relay: {args.wheel} wheel around {args.target:g} rad/s, +-{args.amplitude:g} "
                f"PWM for {args.duration:g} s (the robot pivots on the other wheel)",
                file=sys.stderr,
            )
        try:
            trace = run_experiment(session, args, payload, period)
            result = relay_result(trace, args.controller)
        except (ExperimentFailed, ValueError) as exc:
            return fail(str(exc))
        if args.apply:
            # The fitted wheel time constant drives the PID's reference model: the step
            # then follows the wheel's own response instead of overshooting (tuning.md).
            tau = None if result.model is None else result.model.time_constant
            applied, apply_error = _try_apply(session, args, result.gains[args.rule], tau)
    if args.json:
        print(
            json.dumps(
                {
                    "experiment": "relay",
                    "wheel": args.wheel,
                    "end": trace.end,
                    "samples": len(trace.samples),
                    "result": result.as_dict(),
                    "applied": applied,
                    "apply_error": apply_error,
                }
            )
        )
        return _finish(args, lambda path: plot_relay(trace, result, path), apply_error)
    r, mdl = result.relay, result.model
    print(f"relay {args.wheel}: {len(trace.samples)} ticks, {r.cycles} cycles used ({trace.end})")
    if mdl is not None:
        print(
            f"  wheel model   K = {mdl.gain:.4f} rad/s per PWM, tau = {mdl.time_constant:.3f} s, "
            f"deadband {mdl.deadband:.1f} PWM (fit rms {mdl.rms:.3f} rad/s)"
        )
    print(f"  K_u = {result.k_u:.2f} PWM per rad/s, P_u = {result.p_u:.3f} s ({result.basis})")
    print(
        f"  describing function: K_u = {r.ku:.2f}, P_u = {r.pu:.3f} s "
        f"(relay limit cycle, a = {r.amplitude:.3f} rad/s, d = {result.d:g} PWM)"
    )
    _print_gains(result.gains, args.rule if applied else None)
    if applied:
        print(
            f"applied {args.rule} to the {args.wheel} wheel (config revision {applied['revision']})"
        )
    elif apply_error is None:
        print(f"not applied: add --apply (--rule {args.rule})")
    return _finish(args, lambda path: plot_relay(trace, result, path), apply_error)


def _tune_ultimate(args: argparse.Namespace) -> int:
    from robotd.tuning_session import encoder_resolution, ultimate_search

    applied, apply_error = None, None
    with open_session(args) as session:
        require_alive(session, args)
        status = _status(session, args)
        if not is_simulated(status) and not args.force:
            raise UsageError(
                "the ultimate method drives the wheel loop to sustained oscillation (current "
                "peaks): refused on a real robot; use --method relay, or add --force"
            )
        period = _period(status)
        cpr = _counts_per_rev(session, args)
        resolution = None if cpr is None else encoder_resolution(cpr, period)

        def trial(kp: float) -> Trace:
            if not args.json:
                print(f"ultimate: P only, Kp = {kp:.2f} for {args.duration:g} s", file=sys.stderr)
            payload = {
                "wheel": args.wheel,
                "experiment": "ultimate",
                "target": args.target,
                "amplitude": args.amplitude,
                "duration": args.duration,
                "kp": kp,
            }
            return run_experiment(session, args, payload, period)

        try:
            result, traces = ultimate_search(
                trial,
                args.kp_start,
                args.kp_factor,
                args.kp_max,
                args.controller,
                resolution=resolution,
            )
        except (ExperimentFailed, ValueError) as exc:
            return fail(str(exc))
        if args.apply:
            applied, apply_error = _try_apply(session, args, result.gains[args.rule])
    if args.json:
        print(
            json.dumps(
                {
                    "experiment": "ultimate",
                    "wheel": args.wheel,
                    "result": result.as_dict(),
                    "applied": applied,
                    "apply_error": apply_error,
                }
            )
        )
        return _finish(args, lambda path: plot_ultimate(traces, result, path), apply_error)
    print(
        f"ultimate {args.wheel}: {len(traces)} trials, peak ratio per Kp: "
        + ", ".join(f"{k:.1f}:{r:.2f}" for k, r in result.trials)
    )
    print(f"  K_cr = {result.k_cr:.2f} PWM per rad/s, P_cr = {result.p_cr:.3f} s")
    _print_gains(result.gains, args.rule if applied else None)
    if applied:
        print(
            f"applied {args.rule} to the {args.wheel} wheel (config revision {applied['revision']})"
        )
    return _finish(args, lambda path: plot_ultimate(traces, result, path), apply_error)


def _try_apply(session: Any, args: argparse.Namespace, gains: Any,
               reference_tau: float | None = None) -> tuple[dict[str, Any] | None, str | None]:
    """(what was applied, None) or (None, why not): a refused or unanswered change is said
    after the results, which it had kept from being printed at all (an 8 s relay for nothing)."""
    try:
        return _apply(session, args, gains, reference_tau), None
    except ExperimentFailed as exc:
        return None, str(exc)


def _finish(args: argparse.Namespace, draw: Callable[[str], None],
            apply_error: str | None) -> int:
    code = _plot(args, draw)
    return fail(f"--apply: {apply_error}") if apply_error is not None else code


def _plot(args: argparse.Namespace, draw: Callable[[str], None]) -> int:
    """The plot, once the results are out: one that cannot be written loses none of them (it
    had come first, and a directory named x.png ended the run in a traceback)."""
    if args.plot:
        draw(args.plot)
        if not args.json:
            print(f"plot: {args.plot}")
    return EXIT_OK


# ------------------------------------------------------------------------- register


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "step",
        help="speed step on one wheel under its PID: rise, overshoot, settling, SS error",
        description="Step one wheel's speed target from 0 to SPEED under the configured PID "
        "(the other wheel is held still: the robot pivots) and measure the response.",
    )
    p.add_argument("wheel", choices=("left", "right"))
    p.add_argument("speed", type=_speed, metavar="SPEED", help="wheel speed, rad/s")
    p.add_argument("--duration", type=at_most(MAX_TUNE_DURATION, "s"), default=3.0,
                   help=f"seconds (default 3, at most {MAX_TUNE_DURATION:g})")
    p.add_argument("--amplitude", type=_pwm, default=255.0, help="|PWM| cap (default 255)")
    p.add_argument("--band", type=_band, default=0.05,
                   help="settling band, a fraction of the step in (0, 1) (default 0.05)")
    p.add_argument("--plot", type=png_path, metavar="PNG", help="save a plot")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_step)

    p = sub.add_parser(
        "tune",
        help="find K_u, P_u and PID gains of one wheel (relay, or the course's experiment)",
        description="Relay feedback (default) or the course's ultimate-gain experiment on "
        "one wheel (the robot pivots on the other), then Ziegler-Nichols and Tyreus-Luyben "
        "gains; --apply sets them live.",
    )
    p.add_argument("wheel", choices=("left", "right"))
    p.add_argument("--method", choices=("relay", "ultimate"), default="relay")
    p.add_argument("--target", type=_speed, default=8.0, help="wheel speed, rad/s (default 8)")
    p.add_argument(
        "--amplitude",
        type=_pwm,
        default=None,
        help="relay: +-PWM around the bias (default 60); ultimate: |PWM| cap (255)",
    )
    p.add_argument(
        "--hysteresis",
        type=at_most(MAX_TUNE_HYSTERESIS, "rad/s", zero=True),
        default=0.3,
        help="relay band, rad/s (default 0.3: above the encoder's resolution)",
    )
    p.add_argument(
        "--duration",
        type=at_most(MAX_TUNE_DURATION, "s"),
        default=None,
        help=f"seconds (default 8 for relay, 4 per ultimate trial; at most "
        f"{MAX_TUNE_DURATION:g})",
    )
    p.add_argument(
        "--controller",
        choices=("PI", "PID"),
        default="PI",
        help="which row of the tables (default PI: the wheel loop has no D)",
    )
    p.add_argument(
        "--rule",
        choices=("zn", "tyreus-luyben"),
        default="tyreus-luyben",
        help="gains to --apply (default tyreus-luyben, the gentler)",
    )
    p.add_argument("--apply", action="store_true", help="set the gains through config")
    p.add_argument("--force", action="store_true", help="ultimate: allow on a real robot")
    p.add_argument("--kp-start", type=positive, default=10.0, help="ultimate: first Kp")
    p.add_argument("--kp-factor", type=positive, default=1.1, help="ultimate: Kp step factor")
    p.add_argument("--kp-max", type=positive, default=300.0, help="ultimate: give up above")
    p.add_argument("--plot", type=png_path, metavar="PNG", help="save a plot")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_tune_defaults)


def _tune_defaults(args: argparse.Namespace) -> int:
    if args.kp_factor <= 1.0:
        raise UsageError(f"--kp-factor must be > 1, got {args.kp_factor}")
    if args.amplitude is None:
        args.amplitude = 60.0 if args.method == "relay" else 255.0
    if args.duration is None:
        args.duration = 8.0 if args.method == "relay" else 4.0
    return cmd_tune(args)
