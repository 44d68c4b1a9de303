"""``python -m bench [--long] [--only NAME ...] [--list] [--markdown FILE]``.

Figures go to stdout as JSON lines as soon as each group finishes; the table goes to stderr at
the end. ``--only`` takes group names (``quality``, ``lateness``, ...) or figure names (the
group that measures the figure is run); repeatable or comma-separated.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from bench.report import Figure, markdown_table, not_measured, render_table

Group = Callable[..., list[Figure]]


def _groups() -> dict[str, tuple[Group, tuple[str, ...]]]:
    """name -> (function, the figures it yields); imported lazily (zenoh is heavy)."""
    from bench import foxglove, live, quality, ros2, web

    return {
        "quality": (lambda _ctx: quality.figures(), (
            "odom_error_euler", "odom_error_exact", "odom_error_every_sample",
            "step_overshoot_autotuned",
            "step_settling_autotuned", "step_sse_autotuned", "step_overshoot_zn",
            "step_settling_zn", "step_sse_zn", "step_overshoot_default", "step_settling_default",
            "goto_position_error_max", "goto_heading_error_max", "goto_time_ratio_median",
            "goto_time_ratio_max", "goto_wheel_peak",
            *(f"goto_goal_{i:02d}" for i in range(1, 21)))),
        "lateness": (live.lateness, ("tick_lateness_p50", "tick_lateness_p99",
                                     "tick_lateness_max")),
        "pipeline": (live.pipeline, ("cpu_per_tick", "rss_steady", "tick_work_p50",
                                     "odom_latency_p50", "odom_latency_p99",
                                     "log_bytes_per_hour")),
        "shell": (live.shell, ("cpu_per_tick_shell",)),
        "cmd_latency": (live.cmd_latency, ("cmd_to_motor_p50", "cmd_to_motor_p99")),
        "max_rate": (live.max_rate, ("max_loop_rate", "max_loop_rate_floor",
                                     "cpu_per_extra_tick")),
        "recompute": (live.recompute, ("recompute_throughput",)),
        "startup": (live.startup, ("robotd_start_to_ready", "robotctl_status_wall")),
        "rss": (live.rss, ("rss_growth_1h",)),
        "foxglove": (foxglove.figures, ("foxglove_cpu_per_tick", "foxglove_stall_lateness_p99")),
        "web": (web.figures, ("web_rss_cost", "web_late_ticks_pages", "web_late_ticks_flood")),
        "ros2": (ros2.figures, ("ros2_on_tick_p50", "ros2_resume_after_router")),
    }


def select(groups: dict[str, tuple[Group, tuple[str, ...]]], only: Sequence[str]) -> list[str]:
    """Group names to run for ``--only`` words (group or figure names); all when empty."""
    if not only:
        return list(groups)
    wanted: list[str] = []
    for word in only:
        hits = [g for g, (_f, names) in groups.items() if word == g or word in names]
        if not hits:
            hits = [g for g, (_f, names) in groups.items()
                    if g.startswith(word) or any(n.startswith(word) for n in names)]
        if not hits:
            raise ValueError(f"--only {word!r}: no such group or figure "
                             f"(groups: {', '.join(groups)}; see --list)")
        wanted += [g for g in hits if g not in wanted]
    return [g for g in groups if g in wanted]  # keep the canonical order


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return f"{os.cpu_count()} CPUs, {model}, Python {platform.python_version()}"


CHECKOUT = Path(__file__).resolve().parent.parent
PACKAGES = ("daemon/robotd", "clients/robotctl", "bench")
"""The source trees the bench runs, relative to the checkout."""


def compile_bytecode(root: Path = CHECKOUT) -> int:
    """Compile robotd's, robotctl's and the bench's sources under `root` to bytecode, as
    ``pip install`` does on the robot, and return how many modules had none. A checkout run
    with ``PYTHONDONTWRITEBYTECODE`` set never caches bytecode: each start would compile ~60
    modules again, and the compiler's leftovers cost ~0.5 MB of RSS that an installed robotd
    has not. RuntimeError when a module cannot be compiled (a read-only tree, a syntax error):
    the figures would not be those of robotd as installed."""
    import compileall
    import importlib.util

    sources = [p for d in PACKAGES for p in (root / d).rglob("*.py")]
    missing = sum(not Path(importlib.util.cache_from_source(str(p))).exists() for p in sources)
    for d in PACKAGES:
        if not compileall.compile_dir(root / d, quiet=1):
            raise RuntimeError(f"cannot compile the sources in {root / d} to bytecode")
    return missing


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    parser.add_argument("--long", action="store_true",
                        help="soak runs: 60 s per loop rate, 1 h RSS run at 100 Hz")
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help="run only these groups/figures (repeatable, comma-separated)")
    parser.add_argument("--list", action="store_true", help="list groups and figures, exit")
    parser.add_argument("--markdown", metavar="FILE", help="also write the table as Markdown")
    parser.add_argument("--keep", action="store_true", help="keep the scratch directory")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when a figure misses its goal (default: 0 once measured)")
    args = parser.parse_args(argv)

    groups = _groups()
    if args.list:
        for g, (_f, names) in groups.items():
            print(f"{g}: {', '.join(names)}")
        return 0
    words = [w for item in args.only for w in item.split(",") if w]
    try:
        chosen = select(groups, words)
    except ValueError as exc:
        parser.error(str(exc))

    from bench.live import Context
    from bench.procs import kill_workers

    ctx = Context(long=args.long)
    figures: list[Figure] = []
    t_all = time.monotonic()
    print(f"bench: {machine()}; {'long' if args.long else 'quick'} mode; scratch {ctx.root}",
          file=sys.stderr)
    print(f"bench: bytecode as installed ({compile_bytecode()} modules compiled now)",
          file=sys.stderr)
    try:
        for g in chosen:
            fn, names = groups[g]
            t0 = time.monotonic()
            try:
                got = fn(ctx)
            except Exception as exc:  # one broken group must not hide the others' figures
                traceback.print_exc(file=sys.stderr)
                reason = f"{g} failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
                got = [not_measured(n, "", "", reason) for n in names]
            finally:
                kill_workers()
            for fig in got:
                print(fig.json_line(), flush=True)
            figures += got
            print(f"bench: {g} done in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    finally:
        if not args.keep:
            shutil.rmtree(ctx.root, ignore_errors=True)
    print(f"bench: total {time.monotonic() - t_all:.1f} s", file=sys.stderr)
    render_table(figures, sys.stderr, title=f"robotd bench ({machine()})")
    if args.markdown:
        Path(args.markdown).write_text(markdown_table(figures) + "\n")
    failed = [f for f in figures if f.ok is False]
    return 1 if failed and args.strict else 0
