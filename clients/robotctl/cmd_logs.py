"""robotctl log tools: info, replay, plot, recompute, recover (MCAP files written by robotd).

The arguments and the printing; reading, checking, salvage and recompute are
:mod:`robotd.logs`. Every problem with a file (missing, empty, not MCAP, truncated, a record
that is not JSON) is named with the file, exit 1, never a traceback. A truncated file (a crash,
a pulled plug) is what ``recover`` is for; the others point there.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from robotctl.argtypes import is_robot_name, png_path, positive, robot_name
from robotctl.cli import EXIT_FAILED, EXIT_OK, CommandFailed
from robotd.logs.reader import (
    LogError,
    Message,
    Run,
    check_file,
    describe,
    iso,
    iter_messages,
    iter_run,
    open_log,
    open_run,
)

# Topics replayed by default: what the daemon publishes. Commands (cmd_vel, goal, stop) would
# drive a live robot, so they are replayed only when asked for by --topic.
REPLAY_DEFAULT_TOPICS = ("/odom", "/wheels", "/status", "/events")


Handler = Callable[[argparse.Namespace], int]


def _named_errors(handler: Handler) -> Handler:
    """A LogError (from opening or, mid-way, from reading) exits 1 with its message."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except LogError as exc:
            raise CommandFailed(str(exc)) from None

    return run


# ---------------------------------------------------------------------------- info


def _short(value: str, width: int = 70) -> str:
    return value if len(value) <= width else f"{value[: width - 12]}... ({len(value)} chars)"


def cmd_info(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    info = describe(open_log(args.file))
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    console = Console(highlight=False, soft_wrap=True)
    # Everything below comes from the file: escaped, so "[/]" in a topic is text, not markup.
    e = escape
    console.print(f"[bold]{e(info['file'])}[/]  {info['bytes']} bytes, written by "
                  f"{e(str(info['library']))}")
    if info["start"]:
        console.print(
            f"span       {info['start']} .. {info['end']}  ({info['duration_s']:.3f} s)"
        )
    ratio = info["uncompressed_bytes"] / info["bytes"] if info["bytes"] else 0.0
    console.print(
        f"messages   {info['messages']} in {info['chunks']} chunks "
        f"({e(', '.join(info['compression'])) or 'no chunks'}; {ratio:.1f}x vs raw records)"
    )
    table = Table("topic", "count", "rate Hz", "schema", "encoding", box=None)
    for t in info["topics"]:
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.2f}"
        table.add_row(e(t["topic"]), str(t["count"]), rate, e(t["schema"] or "-"),
                      e(t["message_encoding"]))
    console.print(table)
    for name, values in info["metadata"].items():
        console.print(f"[bold]metadata {e(name)}[/]")
        for k, v in values.items():
            console.print(f"  {e(k)} = {e(_short(v))}")
    return EXIT_OK


# ---------------------------------------------------------------------------- replay


REPLAY_MAX_GAP_S = 5.0
"""A message due more than this after now (in the log's seconds) is a jump of the log's clock
(an NTP step, a file joined across hours): skipped, where replay had slept through it, looking
hung."""
REPLAY_MAX_LAG_S = 0.5
"""A message overdue by more than this: the log's clock stepped back (or this machine fell
behind): the spacing restarts from it, where every later message had gone out at once."""


class ReplayClock:
    """When each message goes out: at the file's own spacing, divided by `speed` (None: as
    fast as it goes), from the first; a step of the log's clock beyond the bounds above is
    taken as none (the message is due now, the spacing after it the file's)."""

    def __init__(self, speed: float | None) -> None:
        self.speed = speed
        self._first: int | None = None
        self._start = 0.0

    def wait(self, log_time: int, now: float) -> tuple[float, float | None]:
        """(seconds to wait before sending the message logged at `log_time`, the size of a
        step of the log's clock taken as none here, or None)."""
        if self.speed is None:
            return 0.0, None
        if self._first is None:
            self._first, self._start = log_time, now
        due = self._start + (log_time - self._first) / 1e9 / self.speed - now
        # The gap in the log's own seconds: at --speed 0.01 a tick's 0.1 s is a 10 s wait,
        # which had counted as a jump, and the whole log went out at once.
        if due * self.speed > REPLAY_MAX_GAP_S or due < -REPLAY_MAX_LAG_S:
            self._start -= due
            return 0.0, due
        return max(0.0, due), None


def paced(messages: Iterable[Message], wanted: set[str], total: int, clock: ReplayClock,
          now: Callable[[], float], sleep: Callable[[float], object],
          said_step: Callable[[float, int], None]) -> Iterator[Message]:
    """The `total` messages of the `wanted` topics, each once it is due on the file's own
    timeline (every topic's messages pace it, from the first wanted one to the last): a sparse
    topic (/goal, /tune, /status) has gaps beyond REPLAY_MAX_GAP_S, and each had been taken for
    a step of the log's clock (four goals over 137 s went out in 0.34 s)."""
    left = total
    for message in messages:
        wanted_now = message.topic in wanted
        if left == total and not wanted_now:
            continue  # before the first wanted one: nothing to pace yet
        delay, step = clock.wait(message.log_time, now())
        if step is not None:
            said_step(step, message.log_time)
        if delay > 0:
            sleep(delay)
        if wanted_now:
            yield message
            left -= 1
            if not left:
                return


def cmd_replay(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import Progress

    from robotctl.session import Unreachable, alive_robots, endpoints, open_session

    log = open_log(args.file)
    counts = log.topic_counts()
    if args.topic:
        missing = sorted(set(args.topic) - counts.keys())
        if missing:
            raise CommandFailed(
                f"{log.path}: no topic {', '.join(missing)} in this file "
                f"(it has {', '.join(sorted(counts))})"
            )
        topics = sorted(set(args.topic))
    else:
        topics = [t for t in REPLAY_DEFAULT_TOPICS if counts.get(t)]
    total = sum(counts.get(t, 0) for t in topics)
    if total == 0:
        raise CommandFailed(
            f"{log.path}: no messages on {', '.join(topics or REPLAY_DEFAULT_TOPICS)} to replay"
        )
    name = args.replay_name or log.robot_name or args.name
    if not is_robot_name(name):  # a "*" would publish as every robot
        raise CommandFailed(f"{log.path}: the robot name in its metadata, {name!r}, is not a "
                            "robot name; give --as NAME")
    speed = None if args.fast else args.speed
    sent: dict[str, int] = {}
    try:
        with open_session(args) as session:
            import zenoh

            if name in alive_robots(session, name):
                raise CommandFailed(
                    f"robot {name!r} is live on this bus: replaying its log would interleave "
                    "with its own odometry, status and events; give --as NAME for a name that "
                    "is not live"
                )
            # A daemon of that name that starts while the replay runs would obey a replayed
            # /goal or /tune (a relay ran a wheel for a second): its tokens end the replay.
            # An instance token comes when its session opens, before it subscribes to any
            # command; `alive` once it does.
            came_up = threading.Event()
            watcher = session.liveliness().declare_subscriber(
                f"robot/{name}/**",
                lambda s: came_up.set() if s.kind == zenoh.SampleKind.PUT else None,
                history=True)
            publishers = {
                t: session.declare_publisher(
                    f"robot/{name}/{t.lstrip('/')}",
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,  # --fast loses nothing
                    reliability=zenoh.Reliability.RELIABLE,
                )
                for t in topics
            }
            where = args.zenoh_config or ", ".join(endpoints(args))
            print(
                f"replaying {total} messages of {log.path} as robot/{name}/... via {where}",
                file=sys.stderr,
            )
            clock = ReplayClock(speed)

            def said_step(step: float, log_time: int) -> None:
                progress.console.print(
                    f"the log's clock jumps {'ahead' if step > 0 else 'back'} by "
                    f"{abs(step) * (speed or 1.0):.1f} s at {iso(log_time)}: replayed as no gap")

            # Streamed from the file (a 256 MiB log is not loaded at once); progress on stderr.
            with Progress(console=Console(stderr=True), transient=True) as progress:
                task = progress.add_task("replay", total=total)
                messages = iter_messages(log, None if speed is not None else topics)
                for message in paced(messages, set(topics), total, clock, time.monotonic,
                                     came_up.wait, said_step):
                    if came_up.is_set():
                        raise CommandFailed(
                            f"a robotd named {name!r} came up on this bus during the replay: "
                            f"stopped after {sum(sent.values())} of {total} messages (it would "
                            "take the replayed commands for its own); give --as NAME")
                    publishers[message.topic].put(message.data)
                    sent[message.topic] = sent.get(message.topic, 0) + 1
                    progress.advance(task)
            # Closing at once can drop what is still queued for the router: a round trip
            # to it on the same link first lets the queued samples out.
            for _reply in session.liveliness().get(f"robot/{name}/alive", timeout=1.0):
                pass
            for pub in publishers.values():
                pub.undeclare()
            watcher.undeclare()
    except Unreachable as exc:
        print(f"robotctl: {exc}", file=sys.stderr)
        return EXIT_FAILED
    summary = ", ".join(f"{t} {n}" for t, n in sorted(sent.items()))
    print(f"replayed {sum(sent.values())} messages: {summary}")
    return EXIT_OK


# ---------------------------------------------------------------------------- plot


@dataclass
class PlotSeries:
    t: list[float] = field(default_factory=list)
    values: dict[str, list[float]] = field(default_factory=dict)

    def add(self, t: float, **values: float) -> None:
        self.t.append(t)
        for k, v in values.items():
            self.values.setdefault(k, []).append(float(v))

    def break_line(self, t: float) -> None:
        """No line drawn across `t` (matplotlib leaves a NaN's segments out)."""
        if self.t:
            self.add(t, **dict.fromkeys(self.values, math.nan))


PLOT_GAP_S = 1.0
"""Files of a run further apart than this are drawn with a break between them, and said:
a missing file had been drawn as straight ramps across its time."""


def plot_series(run: Run, gaps: list[str] | None = None) -> tuple[PlotSeries, PlotSeries]:
    """(odom: x, y, theta; wheels: per wheel target, measured, pwm, p, i, d) over time; each
    gap of more than PLOT_GAP_S between two files breaks the lines and is added to `gaps`."""
    odom, wheels = PlotSeries(), PlotSeries()
    t0: int | None = None
    last: Message | None = None
    for m in iter_run(run, ["/odom", "/wheels"]):
        msg = m.record()
        t0 = m.log_time if t0 is None else t0
        t = (m.log_time - t0) / 1e9
        if last is not None and m.path != last.path and (m.log_time - last.log_time) / 1e9 \
                > PLOT_GAP_S:
            odom.break_line(t)
            wheels.break_line(t)
            if gaps is not None:
                gaps.append(f"a gap of {(m.log_time - last.log_time) / 1e9:.1f} s between "
                            f"{last.path.name} and {m.path.name} (a file missing?): not drawn")
        last = m
        try:
            if m.topic == "/odom":
                odom.add(t, x=msg["x"], y=msg["y"], theta=msg["theta"])
            else:
                values = {}
                for side in ("left", "right"):
                    w = msg[side]
                    for k in ("target", "measured", "pwm", "p", "i", "d"):
                        values[f"{side}_{k}"] = w[k]
                    values[f"{side}_ff"] = w.get("ff", 0.0)
                wheels.add(t, **values)
        except (KeyError, TypeError, ValueError, ArithmeticError):  # absent, or no number
            raise CommandFailed(f"{m.where()}: lacks the fields plot needs") from None
    return odom, wheels


def cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = open_run(args.files)
    if not run.files:
        raise CommandFailed("; ".join(map(str, run.damaged)))
    robots = sorted({log.robot_name or "?" for log in run.files})
    if len(robots) > 1:  # they had been drawn as one run, one robot's end joined to another's
        raise CommandFailed(f"files of robots {', '.join(robots)}: plot each robot's apart")
    gaps: list[str] = []
    odom, wheels = plot_series(run, gaps)
    for problem in run.damaged:  # the run is plotted without them
        print(f"robotctl: warning: left out {problem}", file=sys.stderr)
    for gap in gaps:
        print(f"robotctl: warning: {gap}", file=sys.stderr)
    names = [log.path.name for log in run.files]
    if not odom.t and not wheels.t:
        raise CommandFailed(f"{', '.join(map(str, args.files))}: no /odom or /wheels messages "
                            "to plot")
    fig = plt.figure(figsize=(14, 9), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=(1, 1.4))
    ax_xy = fig.add_subplot(grid[:, 0])
    ax_speed = fig.add_subplot(grid[0, 1])
    ax_pwm = fig.add_subplot(grid[1, 1], sharex=ax_speed)
    ax_pid = fig.add_subplot(grid[2, 1], sharex=ax_speed)
    title = run.files[0].robot_name or "robot"
    span = names[0] if len(names) == 1 else f"{names[0]} .. {names[-1]} ({len(names)} files)"
    fig.suptitle(f"{title}: {span}")

    if odom.t:
        x, y = odom.values["x"], odom.values["y"]
        ax_xy.plot(x, y, color="tab:blue", lw=1.5, label="path (odom)")
        ax_xy.plot(x[0], y[0], "o", color="tab:green", label="start")
        ax_xy.plot(x[-1], y[-1], "s", color="tab:red", label="end")
        th = odom.values["theta"][-1]
        ax_xy.annotate(
            "", xy=(x[-1] + 0.1 * math.cos(th), y[-1] + 0.1 * math.sin(th)),
            xytext=(x[-1], y[-1]), arrowprops={"arrowstyle": "->", "color": "tab:red"},
        )
    ax_xy.set(title="trajectory", xlabel="x (m)", ylabel="y (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend(loc="best")

    colors = {"left": "tab:blue", "right": "tab:orange"}
    if wheels.t:
        t, v = wheels.t, wheels.values
        for side, c in colors.items():
            ax_speed.plot(t, v[f"{side}_target"], "--", color=c, lw=1.2, label=f"{side} target")
            ax_speed.plot(t, v[f"{side}_measured"], "-", color=c, lw=1.0, label=f"{side} measured")
            ax_pwm.step(t, v[f"{side}_pwm"], where="post", color=c, lw=1.0, label=f"{side} PWM")
            for k, style in (("p", "-"), ("i", "--"), ("d", ":"), ("ff", "-.")):
                label = f"{side} {k.upper()}"
                ax_pid.plot(t, v[f"{side}_{k}"], style, color=c, lw=1.0, label=label)
    ax_speed.set(title="wheel speed: target vs measured", ylabel="rad/s")
    ax_pwm.set(title="motor PWM", ylabel="PWM (-255..255)")
    ax_pwm.axhline(255, color="grey", lw=0.5)
    ax_pwm.axhline(-255, color="grey", lw=0.5)
    ax_pid.set(
        title="PID terms and feedforward (PWM = P + I + D + FF, clamped)",
        ylabel="PWM units", xlabel="time since start (s)",
    )
    for ax in (ax_speed, ax_pwm, ax_pid):
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="best", fontsize="small", ncol=2)
    out = Path(args.output)
    try:
        fig.savefig(out, dpi=100)
    except OSError as exc:
        raise CommandFailed(f"{out}: cannot write the plot: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    print(f"wrote {out} ({len(odom.t)} odom, {len(wheels.t)} wheels samples)")
    return EXIT_OK


# ---------------------------------------------------------------------------- recover


def cmd_recover(args: argparse.Namespace) -> int:
    from robotd.logs.salvage import salvage

    path = Path(args.file)
    check_file(path, finished=False)
    try:
        log = open_log(path)
    except LogError:
        pass
    else:
        try:  # its summary reads; its chunks too? (a flipped bit had passed for readable)
            for _message in iter_messages(log):
                pass
        except LogError as exc:
            print(f"robotctl: {path}: finished, but {exc}: recovering what comes before",
                  file=sys.stderr)
        else:
            why = "a finished, readable MCAP file: nothing to recover"
            print(json.dumps({"file": str(path), "recovered": False, "reason": why})
                  if args.json else f"{path}: {why}")
            return EXIT_OK
    report = salvage(path, args.output)
    if report.output is not None and report.messages == 0:  # no message is no recovery
        report.output.unlink(missing_ok=True)  # and the report names no file it removed
        report = dataclasses.replace(
            report, output=None, error=f"no whole message before {report.error or 'the end'}")
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    if report.output is None:
        print(f"robotctl: {path}: nothing recovered: {report.error}", file=sys.stderr)
        return EXIT_FAILED
    if not args.json:
        span = ""
        if report.first_time_ns is not None and report.last_time_ns is not None:
            span = f", {iso(report.first_time_ns)} .. {iso(report.last_time_ns)}"
        rest = (f"stopped at damage ({report.error}): the {report.bytes_dropped} bytes after "
                "it are not in it" if report.damaged
                else f"{report.bytes_dropped} torn bytes at the end dropped")
        print(f"recovered {report.messages} messages ({report.chunks} chunks{span}) from {path} "
              f"into {report.output}; {rest}")
    return EXIT_OK


# ---------------------------------------------------------------------------- recompute


def cmd_recompute(args: argparse.Namespace) -> int:
    from robotd.logs.recompute import recompute_file

    reports = [recompute_file(f) for f in args.files]
    if args.json:
        print(json.dumps({"ok": all(r.ok for r in reports),
                          "files": [r.to_dict() for r in reports]}, indent=2))
    for r in reports:
        if not args.json:
            counts = ", ".join(f"{n} {t}" for t, n in r.compared.items())
            span = "" if r.last_tick is None else f" (ticks {r.first_tick}..{r.last_tick})"
            print(f"{r.file}: recomputed {r.ticks} ticks{span}; compared {counts}")
            if r.difference is not None:
                print(f"  DIFFERS at {r.difference.text()}")
            elif r.error is None:
                print("  every output reproduced exactly")
        if r.error is not None:  # the file could not be verified (to its end)
            print(f"robotctl: {r.error}", file=sys.stderr)
    return EXIT_OK if all(r.ok for r in reports) else EXIT_FAILED


# ---------------------------------------------------------------------------- register


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="what an MCAP log holds: span, topics, rates, metadata")
    p.add_argument("file", help="MCAP file")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_named_errors(cmd_info))

    p = sub.add_parser("replay", help="republish a log's bus topics on Zenoh, in time")
    p.add_argument("file", help="MCAP file")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=positive, default=1.0, help="time scale (2 = twice)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible, in order")
    p.add_argument(
        "--as", "--name", dest="replay_name", default=None, metavar="NAME", type=robot_name,
        help="publish as robot/NAME/... (default: the name in the file's metadata); "
        "refused when a robot of that name is live",
    )
    p.add_argument(
        "--topic", action="append", default=None, metavar="TOPIC",
        help=f"logged topic to replay as robot/NAME/<topic>, repeatable "
        f"(default: {' '.join(REPLAY_DEFAULT_TOPICS)})",
    )
    p.set_defaults(func=_named_errors(cmd_replay))

    p = sub.add_parser("plot", help="plot trajectory, wheel speeds, PWM and PID terms")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="MCAP file(s): several files of a run are plotted as one")
    p.add_argument("-o", "--output", required=True, type=png_path, metavar="PNG",
                   help="PNG file to write")
    p.set_defaults(func=_named_errors(cmd_plot))

    p = sub.add_parser(
        "recompute", help="re-run the controller over a log and compare, tick by tick"
    )
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="MCAP file(s), any of a run's, each verified from its own state record")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_named_errors(cmd_recompute))

    p = sub.add_parser("recover", help="rewrite a truncated/unfinished log into a readable one")
    p.add_argument("file", help="MCAP file (e.g. a leftover .mcap.active)")
    p.add_argument("-o", "--output", default=None, help="output file (default: next to it)")
    p.add_argument("--json", action="store_true", help="print the salvage report as JSON")
    p.set_defaults(func=_named_errors(cmd_recover))
