"""``robotctl calibrate``: UMBmark odometry calibration (wheel diameters and track) and scale.

The robot drives, by its own odometry and through the ordinary ``goal`` key (so stop and
e-stop end it as any goal): a straight run of ``--straight`` m and back, then the UMBmark
square of side ``--size`` clockwise and counter-clockwise (``--runs`` each), legs straight and
turns on the spot. After each run where it really stopped, relative to the start, comes from
the user (asked on a terminal: x forward, y left, in m from the start mark) or in ``--sim``
from ``sim/truth`` (``--truth``); ``--measured`` computes from return errors measured earlier,
without driving. The correction (:mod:`robotd.core.umbmark`) gives the radius, the per-wheel
radius factors and the track; ``--apply`` sets them live through the ``config`` key,
``--write FILE`` into a robotd.toml, ``--verify`` drives the squares again to show what is left,
``--plot PNG`` draws the runs (odometry and, with --truth, the true path).

Exit codes: 0 done, 1 refused (implausible measurements, a busy robot) or interrupted, 2 usage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotctl.argtypes import finite, png_path, positive
from robotctl.cli import EXIT_OK, CommandFailed, UsageError
from robotctl.cmd_check import refuse_while_driving
from robotctl.live_config import live_geometry
from robotctl.session import key, open_session, put_json, require_alive
from robotctl.watch import Watch

GOAL_TIMEOUT_S = 30.0
GEOMETRY_KEYS = ("radius", "track", "radius_factor_left", "radius_factor_right")
Pose3 = tuple[float, float, float]


def _bounded(lo: float, hi: float, unit: str) -> Any:
    def parse(text: str) -> float:
        value = positive(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo:g}..{hi:g} {unit}: {text!r}")
        return value
    return parse


def _measured(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(
            f"give 4 numbers, m: CW_X,CW_Y,CCW_X,CCW_Y (return errors, x forward, y left): "
            f"{text!r}"
        )
    values = tuple(finite(p) for p in parts)
    return values  # type: ignore[return-value]


def _runs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 1 <= n <= 5:
        raise argparse.ArgumentTypeError(f"runs must be 1..5 (UMBmark: 5): {text!r}")
    return n


@dataclass
class Run:
    """One driven run: where the odometry believes it ended, where it really did (start
    frame), and the recorded paths for the plot."""

    name: str
    believed: tuple[float, float]
    actual: tuple[float, float] | None = None
    paths: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    origins: dict[str, Pose3] = field(default_factory=dict)
    """start pose of the run per path topic (the plot draws each in its start frame)"""

    @property
    def error(self) -> tuple[float, float]:
        assert self.actual is not None
        return self.actual[0] - self.believed[0], self.actual[1] - self.believed[1]


class Driver:
    """Goals one after the other through the bus; CommandFailed (stop sent) if one fails."""

    def __init__(self, session: Any, args: argparse.Namespace, watch: Watch) -> None:
        self.session, self.args, self.watch = session, args, watch
        self.measured_by_hand = 0  # runs measured by hand so far

    def goal(self, x: float, y: float, theta: float | None = None) -> None:
        payload: dict[str, float] = {"x": x, "y": y}
        if theta is not None:
            payload["theta"] = math.atan2(math.sin(theta), math.cos(theta))
        self.watch.drain_events()
        put_json(self.session, key(self.args, "goal"), payload)
        deadline = time.monotonic() + self.args.goal_timeout
        try:
            while time.monotonic() < deadline:
                event = self.watch.next_event(min(0.1, deadline - time.monotonic()))
                if event is None:
                    continue
                kind, text = event.get("kind"), str(event.get("text", ""))
                if kind == "goal_reached":
                    return
                if kind == "goal_aborted" or (kind == "rejected" and event.get("key") == "goal"):
                    raise CommandFailed(f"calibration interrupted: goal {kind}: {text}")
        except KeyboardInterrupt:
            self.stop()
            raise CommandFailed("interrupted: stop sent") from None
        self.stop()
        raise CommandFailed(f"goal {payload} not reached within {self.args.goal_timeout} s: "
                            "stop sent")

    def stop(self) -> None:
        put_json(self.session, key(self.args, "stop"), {})

    def start(self) -> tuple[Pose3, Pose3 | None]:
        self.watch.settled(timeout=5.0)
        return self.watch.pose(), (self.watch.truth() if self.args.truth else None)

    def run(self, name: str, waypoints: list[tuple[float, float, float | None]],
            measure: bool = True) -> Run:
        from robotd.core.umbmark import in_frame, to_world

        by_hand = measure and not self.args.truth
        if by_hand and self.measured_by_hand:
            # Each stop is measured from the start mark: the run must start there. It had
            # started where the last one stopped, and the errors of the runs added up (a
            # third run 0.69 m and 64 degrees off the mark, a correction 40 % too large).
            _wait_on_mark(name)
        odo0, truth0 = self.start()
        self.watch.record()
        for x, y, theta in waypoints:
            wx, wy = to_world(odo0, x, y)
            self.goal(wx, wy, None if theta is None else odo0[2] + theta)
        odo1, truth1 = self.start()
        run = Run(name, in_frame(odo0, odo1), paths=self.watch.recorded(),
                  origins={"odom": odo0})
        if truth0 is not None and truth1 is not None:
            run.actual = in_frame(truth0, truth1)
            run.origins["sim/truth"] = truth0
        elif measure:
            run.actual = _ask_position(name)
            self.measured_by_hand += 1
        return run


def _wait_on_mark(name: str) -> None:
    print(f"  {name}: put the robot back on the start mark, facing as at the start, then "
          "press Enter: ", end="", file=sys.stderr, flush=True)
    try:
        input()
    except (EOFError, KeyboardInterrupt):  # Ctrl-C here had ended robotctl without a word
        raise CommandFailed("the robot was not put back on the mark: calibration "
                            "abandoned (nothing is driving)") from None


def _ask_position(name: str) -> tuple[float, float]:
    while True:
        print(f"  {name}: where did the robot stop, from the start mark? "
              "x forward, y left, m (e.g. 0.02 -0.05): ", end="", file=sys.stderr, flush=True)
        try:
            line = input()
        except (EOFError, KeyboardInterrupt):
            raise CommandFailed("no measurement given: calibration abandoned (nothing is "
                                "driving)") from None
        parts = line.replace(",", " ").split()
        try:
            if len(parts) != 2:
                raise argparse.ArgumentTypeError("give two numbers")
            return finite(parts[0]), finite(parts[1])
        except argparse.ArgumentTypeError as exc:
            print(f"  {exc}: {line!r}", file=sys.stderr)


def drive_umbmark(driver: Driver, size: float, runs: int) -> list[Run]:
    from robotd.core.umbmark import square

    out = []
    for clockwise in (True, False):
        waypoints: list[tuple[float, float, float | None]] = []
        for x, y, heading in square(size, clockwise):
            waypoints += [(x, y, None), (x, y, heading)]
        for i in range(runs):
            out.append(driver.run(f"{'cw' if clockwise else 'ccw'} {i + 1}", waypoints))
    return out


def _errors(runs: list[Run]) -> Any:
    from robotd.core.umbmark import ReturnErrors

    def centroid(prefix: str) -> tuple[float, float]:
        errs = [r.error for r in runs if r.name.startswith(prefix + " ")]
        return sum(e[0] for e in errs) / len(errs), sum(e[1] for e in errs) / len(errs)

    (x_cw, y_cw), (x_ccw, y_ccw) = centroid("cw"), centroid("ccw")
    return ReturnErrors(x_cw, y_cw, x_ccw, y_ccw)


def _straight_scale(driver: Driver, distance: float) -> tuple[float, Run]:
    """The straight run: out ``distance`` and back; scale = true over believed length."""
    from robotd.core.umbmark import ImplausibleError, check_scale

    run = driver.run("straight", [(distance, 0.0, None)])
    assert run.actual is not None
    scale = math.hypot(*run.actual) / math.hypot(*run.believed)
    try:  # now, before the squares: a wrong scale would make them larger than promised
        check_scale(scale)
    except ImplausibleError as exc:
        raise CommandFailed(f"refused: {exc}") from None
    driver.run("back", [(-distance, 0.0, None)], measure=False)
    return scale, run


def write_geometry(path: Path, values: dict[str, float]) -> None:
    """Set these keys of ``[controller.geometry]`` in a TOML file, keeping everything else
    (comments included); the section is added if missing. CommandFailed if it cannot be."""
    text = geometry_text(path, values)
    try:
        path.write_text(text)
    except OSError as exc:
        raise CommandFailed(f"cannot write {path}: {exc.strerror or exc}") from None


def geometry_text(path: Path, values: dict[str, float]) -> str:
    """The file's text with the keys set (see :func:`write_geometry`); CommandFailed if the
    file cannot be read or the result would not be TOML robotd reads (an inline table
    ``geometry = {...}`` cannot be edited line by line)."""
    import tomllib

    try:
        lines = path.read_text().splitlines() if path.exists() else []
    except (OSError, UnicodeDecodeError) as exc:
        raise CommandFailed(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") \
            from None
    section, seen = None, set()
    out: list[str] = []
    end = None
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("["):
            if section == "controller.geometry":
                end = len(out)
            section = stripped.split("]")[0].strip("[ ")
        elif section == "controller.geometry":
            name = stripped.split("=")[0].strip()
            if name in values and "=" in stripped:
                comment = line[line.index("#"):] if "#" in line else ""
                line = f"{name} = {values[name]!r}" + (f"  {comment}" if comment else "")
                seen.add(name)
        out.append(line)
    if section == "controller.geometry":
        end = len(out)
    missing = [f"{k} = {v!r}" for k, v in values.items() if k not in seen]
    if end is None:
        out += ["", "[controller.geometry]", *missing]
    else:
        out[end:end] = missing
    text = "\n".join(out) + "\n"
    try:
        tomllib.loads(text)  # never write a file robotd cannot read
    except tomllib.TOMLDecodeError as exc:
        raise CommandFailed(f"cannot set [controller.geometry] in {path}: {exc} (is it an "
                            "inline table? write it as a [controller.geometry] section)") \
            from None
    return text


def cmd_calibrate(args: argparse.Namespace) -> int:
    from robotd.core.umbmark import ImplausibleError, corrected_geometry, correction

    if args.measured is None and not args.truth and not sys.stdin.isatty():
        raise UsageError("no way to measure: answer on a terminal, or give --measured "
                         "(or --truth with robotd --sim)")
    result: dict[str, Any] = {"size": args.size}
    before: list[Run] = []
    after: list[Run] = []
    with open_session(args) as session:
        require_alive(session, args)
        live = live_geometry(session, args, GEOMETRY_KEYS)
        with Watch(session, args) as watch:
            if args.measured is not None:
                errors = _typed_errors(args.measured)
                scale = args.straight_measured / args.straight if args.straight_measured else 1.0
            else:
                if args.truth:
                    watch.truth(timeout=2.0)  # fails now, not after driving, without --sim
                refuse_while_driving(watch)
                driver = Driver(session, args, watch)
                scale, straight = _straight_scale(driver, args.straight)
                before = drive_umbmark(driver, args.size, args.runs)
                errors = _errors(before)
                result["straight"] = {"believed": straight.believed, "actual": straight.actual}
            try:
                corr = correction(errors, args.size, live["track"], scale)
            except ImplausibleError as exc:
                raise CommandFailed(f"refused: {exc}") from None
            new = corrected_geometry(corr, live["radius"], live["track"],
                                     live["radius_factor_left"], live["radius_factor_right"])
            result |= {"errors": _as_dict(errors), "e_max": errors.e_max,
                       "correction": corr.as_dict(), "live": live, "corrected": new}
            outside = _outside_bounds(new)
            if outside is not None:
                result["outside_bounds"] = outside
                if args.apply or args.write:
                    _report(args, result)  # what was measured is not lost with the refusal
                    raise CommandFailed(
                        f"refused: the corrected geometry is outside robotd's bounds "
                        f"({outside}): nothing applied or written. Measure again; if earlier "
                        "passes drifted, set radius_factor_left and _right back to 1.0 and "
                        "calibrate afresh")
            if args.apply:
                try:
                    result["applied"] = _apply(session, args, new)
                except CommandFailed:
                    _report(args, result)  # what was measured is not lost with the refusal
                    raise
                if args.verify and args.measured is None:
                    # The same driver: it asks for the start mark before each run measured by
                    # hand (a new one had driven the first verify square at once, off the mark).
                    after = drive_umbmark(driver, args.size, args.runs)
                    result["after"] = {"errors": _as_dict(_errors(after)),
                                       "e_max": _errors(after).e_max}
    if args.write:
        try:
            write_geometry(Path(args.write), new)
            result["written"] = args.write
        except CommandFailed:
            _report(args, result)  # the correction measured is not lost with the file
            raise
    _report(args, result)
    if args.plot:  # after the report: a plot that cannot be written loses none of it
        from robotctl.calibrate_plot import plot_runs

        plot_runs(before, after, args.plot)
        if not args.json:
            print(f"plot: {args.plot}")
    return EXIT_OK


def _outside_bounds(new: dict[str, float]) -> str | None:
    """Why robotd would refuse the corrected keys, or None: corrections multiply, so a few
    passes (or one mismeasured) could carry a radius factor past its 0.8-1.2, and --write had
    written a file robotd then refused to start with (exit 2)."""
    from pydantic import ValidationError

    from robotd.core.params import Geometry
    from robotd.messages import describe

    try:
        Geometry.model_validate(new)  # only the corrected keys: no field checks another
    except ValidationError as exc:
        return describe(exc)
    return None


def _typed_errors(values: tuple[float, float, float, float]) -> Any:
    from robotd.core.umbmark import ImplausibleError, ReturnErrors

    try:
        return ReturnErrors(*values)
    except ImplausibleError as exc:
        raise CommandFailed(f"refused: {exc}") from None


def _as_dict(errors: Any) -> dict[str, float]:
    return {"x_cw": errors.x_cw, "y_cw": errors.y_cw, "x_ccw": errors.x_ccw,
            "y_ccw": errors.y_ccw}


def _apply(session: Any, args: argparse.Namespace, new: dict[str, float]) -> dict[str, Any]:
    from robotctl.cmd_live import NoAnswer, _query_json

    change = {"controller": {"geometry": new}}
    try:
        reply = _query_json(session, key(args, "config"), payload=change, timeout=2.0)
    except NoAnswer as exc:  # taken, not refused: a slow daemon may still apply it
        raise CommandFailed(f"{exc}: the geometry may or may not be applied; `robotctl status` "
                            "and the daemon's config query tell") from None
    except ValueError as exc:
        raise CommandFailed(f"geometry change refused: {exc}") from None
    return {"change": change, "revision": reply.get("revision") if isinstance(reply, dict)
            else None}


def _report(args: argparse.Namespace, result: dict[str, Any]) -> None:
    if args.json:
        print(json.dumps(result))
        return
    e, c, new, live = result["errors"], result["correction"], result["corrected"], result["live"]
    print(f"UMBmark {args.size:g} m: return errors cw ({e['x_cw']:+.4f}, {e['y_cw']:+.4f}) m, "
          f"ccw ({e['x_ccw']:+.4f}, {e['y_ccw']:+.4f}) m; E_max {result['e_max']:.4f} m")
    print(f"  turn error alpha {math.degrees(c['alpha']):+.3f} deg, leg curve beta "
          f"{math.degrees(c['beta']):+.3f} deg, D_R/D_L {c['diameter_ratio']:.5f}, "
          f"scale {c['scale']:.5f}")
    print("  [controller.geometry]")
    for k in GEOMETRY_KEYS:
        print(f"  {k} = {new[k]!r}    # was {live[k]!r}")
    if "outside_bounds" in result:
        print(f"  outside robotd's bounds ({result['outside_bounds']}): robotd would refuse it")
    elif "applied" in result:
        print(f"  applied live (config revision {result['applied']['revision']})")
    elif "written" not in result:
        print("  not applied: add --apply (live) or --write robotd.toml")
    if "written" in result:
        print(f"  written to {result['written']} (robotd reads it at its next start)")
    if "after" in result:
        print(f"  after: E_max {result['after']['e_max']:.4f} m")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="UMBmark odometry calibration: wheel diameters, track, scale",
        description="Drive a straight run and the UMBmark square clockwise and counter-"
        "clockwise, measure where the robot stopped, and correct radius, per-wheel radius "
        "factors and track (Borenstein & Feng). Needs free floor of size x size on both "
        "sides of the start.",
    )
    p.add_argument("--size", type=_bounded(0.2, 5.0, "m"), default=1.0,
                   help="side of the square, m (default 1)")
    p.add_argument("--straight", type=_bounded(0.2, 10.0, "m"), default=None,
                   help="straight run for the scale, m (default: --size)")
    p.add_argument("--runs", type=_runs, default=1, help="runs per direction (default 1)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--truth", action="store_true",
                     help="robotd --sim: where it stopped from robot/<name>/sim/truth")
    how.add_argument("--measured", type=_measured, default=None, metavar="CWX,CWY,CCWX,CCWY",
                     help="return errors measured earlier, m (true minus odometry, x forward, "
                     "y left; write --measured=-0.01,... for a leading minus): compute only")
    p.add_argument("--straight-measured", type=_bounded(0.1, 12.0, "m"), default=None,
                   help="with --measured: the true length of the --straight run, m")
    p.add_argument("--apply", action="store_true", help="set the corrected geometry live")
    p.add_argument("--verify", action="store_true", help="with --apply: drive the squares again")
    p.add_argument("--write", metavar="FILE", help="set the corrected keys in this robotd.toml")
    p.add_argument("--plot", type=png_path, metavar="PNG", help="plot of the runs")
    p.add_argument("--goal-timeout", type=_bounded(1.0, 300.0, "s"), default=GOAL_TIMEOUT_S,
                   help="give up on one leg after this, s (default 30)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_checked)


def _checked(args: argparse.Namespace) -> int:
    args.straight = args.straight or args.size
    if args.straight_measured is not None and args.measured is None:
        raise UsageError("--straight-measured goes with --measured")
    if args.verify and (not args.apply or args.measured is not None):
        # it had been ignored without a word: the squares are driven again only with the
        # correction applied live, and only when this run drove them
        raise UsageError("--verify goes with --apply, and not with --measured")
    # Before the robot drives: a path that cannot be written would lose the measurement
    # (--plot is checked by its argument type).
    if args.write:
        target = Path(args.write)
        if not target.expanduser().resolve().parent.is_dir():
            raise UsageError(f"--write: no such directory: {target.parent}")
        if target.exists() and not target.is_file():
            raise UsageError(f"--write: not a file: {target}")
        if not target.exists():  # a mistyped path had made a new file, the real one left
            raise UsageError(f"--write: no such file: {target} (the robotd.toml to correct; "
                             "create it first if it is to be new)")
        geometry_text(target, dict.fromkeys(GEOMETRY_KEYS, 1.0))  # readable and editable
    return cmd_calibrate(args)
