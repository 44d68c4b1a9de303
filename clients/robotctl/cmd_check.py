"""``robotctl check``: is each motor and encoder wired to its side, in its sign?

With the robot on blocks (or free to move a few cm), each wheel in turn gets a low, bounded
PWM for a moment through the daemon's ``spin`` experiment (a ``tune`` request: the same inbox,
e-stop latch and stop as every command; the other wheel at PWM 0; aborted by the daemon if a
wheel turns faster than ``--max-speed``; PWM 0 held afterwards). The encoder counts then say
whether the driven wheel's encoder moved, in the motor's sign, on its side; what the user saw
(asked on a terminal, ``--answers`` for scripts, ``--truth`` from ``sim/truth`` in --sim) tells
an inverted motor from an inverted encoder and swapped motors from swapped encoders
(:mod:`robotctl.wiring`). Without it both candidates are named.

Exit codes: 0 the wiring is right, 1 a fault (the fix is printed) or the check could not run,
2 wrong usage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from robotctl.argtypes import at_most, positive
from robotctl.cli import EXIT_FAILED, EXIT_OK, CommandFailed
from robotctl.live_config import (
    controller_table,
    geometry_values,
    positive_number,
    query_config,
)
from robotctl.session import TuneKeepAlive, key, open_session, put_json, require_alive
from robotctl.watch import Watch
from robotctl.wiring import (
    ANSWER_HELP,
    SIDES,
    WIRING_KEYS,
    Diagnosis,
    Seen,
    Spin,
    diagnose,
    fix_lines,
    seen_from_truth,
)
from robotctl.wiring import parse_answer as _parse_one

START_TIMEOUT_S = 2.0
END_GRACE_S = 2.0
MAX_CHECK_PWM = 127  # the daemon's spin bound: half of pwm_max 255

COUNTS_PER_REV = tuple(f"counts_per_rev_{side}" for side in SIDES)
"""The live geometry's numbers the spin check needs: its stall threshold scales with them."""
GEOMETRY_FLAGS = ("invert_left", "invert_right", *WIRING_KEYS)
"""The live geometry's flags the diagnosis reads: the fix is given against them."""


def _answers(text: str) -> list[Seen | None]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(
            f"give two answers, for the left then the right spin, e.g. left-forward,"
            f"right-forward: {text!r}"
        )
    try:
        return [_parse_one(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _check_pwm(text: str) -> float:
    value = positive(text)
    if value > MAX_CHECK_PWM:
        raise argparse.ArgumentTypeError(f"check PWM must be <= {MAX_CHECK_PWM}: {text!r}")
    return value


def _is_spin_event(event: dict[str, Any]) -> bool:
    kind, text = event.get("kind"), str(event.get("text", ""))
    if kind in ("tune_started", "tune_done", "tune_aborted"):
        return text.startswith("spin")
    return kind == "rejected" and (event.get("key") == "tune" or text.startswith("tune"))


class Overspeed(CommandFailed):
    """The daemon aborted the spin: a wheel turned faster than the bound."""


def run_spin(session: Any, watch: Watch, args: argparse.Namespace, side: str) -> None:
    """One spin, from the request to its end; CommandFailed if refused or interrupted."""
    payload = {"wheel": side, "experiment": "spin", "target": args.max_speed,
               "amplitude": args.pwm, "duration": args.duration}
    watch.drain_events()
    put_json(session, key(args, "tune"), payload)
    alive = TuneKeepAlive(session, key(args, "tune/alive"))
    deadline = time.monotonic() + START_TIMEOUT_S
    started = False
    try:
        while True:
            alive.beat()
            event = watch.next_event(min(0.05, deadline - time.monotonic()))
            if event is not None and _is_spin_event(event):
                kind, text = event["kind"], str(event.get("text", ""))
                if kind == "rejected":
                    raise CommandFailed(f"robotd refused the check: {text}")
                if kind == "tune_started":
                    started = True
                    deadline = time.monotonic() + args.duration + END_GRACE_S
                elif kind == "tune_done":
                    return
                elif "beyond the bound" in text:
                    raise Overspeed(text)
                else:
                    raise CommandFailed(f"check interrupted: {alive.explain(text)}")
            if time.monotonic() > deadline:
                put_json(session, key(args, "stop"), {})
                what = "end" if started else "start"
                raise CommandFailed(f"the spin did not {what} in time: stop sent")
    except KeyboardInterrupt:
        put_json(session, key(args, "stop"), {})
        raise CommandFailed("interrupted: stop sent") from None


BUSY_MODES = {"goal": "a goal", "velocity": "teleop (cmd_vel)", "tuning": "a tuning experiment"}


def refuse_while_driving(watch: Watch) -> None:
    """A check or calibration never takes over a robot that is being driven."""
    mode = watch.fresh("odom", 2.0).get("mode")
    if mode in BUSY_MODES:
        raise CommandFailed(f"refused: {BUSY_MODES[mode]} is active (mode {mode}); "
                            "stop it first (robotctl stop)")


def _ask(side: str) -> Seen | None:
    """Ask on the terminal (only called when stdin is one)."""
    while True:
        print(f"  which wheel turned, and which way? [{ANSWER_HELP}, ? = did not see] ",
              end="", file=sys.stderr, flush=True)
        try:
            line = input()
        except EOFError:
            return None
        try:
            return _parse_one(line)
        except ValueError as exc:
            print(f"  {exc}", file=sys.stderr)


def _measure(session: Any, args: argparse.Namespace, watch: Watch, index: int,
             side: str) -> Spin:
    watch.settled()
    counts0 = watch.counts()
    truth0 = watch.truth() if args.truth else None
    if not args.json:
        print(f"check: {side} motor forward at PWM {args.pwm:g} for {args.duration:g} s: "
              "watch the wheels", file=sys.stderr)
    run_spin(session, watch, args, side)
    watch.settled()
    counts1 = watch.counts()
    delta = (counts1[0] - counts0[0], counts1[1] - counts0[1])
    seen: Seen | None = None
    if args.answers is not None:
        seen = args.answers[index]
    elif truth0 is not None:
        seen = seen_from_truth(truth0, watch.truth())
    elif sys.stdin.isatty() and not args.json:
        seen = _ask(side)
    if not args.json:
        print(f"  counts left {delta[0]:+d}, right {delta[1]:+d}; seen: "
              f"{'?' if seen is None else seen}", file=sys.stderr)
    return Spin(side, delta, seen)  # type: ignore[arg-type]


def _print(diag: Diagnosis) -> None:
    if diag.ok:
        print("wiring OK: each encoder follows its own motor, forward positive")
        return
    if diag.unconfirmed:
        print("NOT CONFIRMED: " + " ".join(diag.notes))
        return
    if diag.candidates:
        print("FAULT: " + " or ".join(", ".join(c.faults) or "?" for c in diag.candidates))
        for note in diag.notes:
            print(f"  {note}")
        for i, cand in enumerate(diag.candidates):
            print(f"  {'either' if i == 0 else 'or'} {', '.join(cand.faults)}:")
            for line in fix_lines(cand.fix) + cand.hardware:
                print(f"    {line}")
        return
    print("FAULT: " + ", ".join(diag.faults or ["unexplained"]))
    for note in diag.notes:
        print(f"  {note}")
    for line in diag.hardware:
        print(f"  fix by hand: {line}")
    if diag.fix:
        print("  fix: set these in robotd.toml (then restart robotd) and check again:")
        for line in fix_lines(diag.fix):
            print(f"    {line}")


def cmd_check(args: argparse.Namespace) -> int:
    from robotctl.cmd_live import fetch_status
    from robotctl.tune_experiment import is_simulated

    with open_session(args) as session:
        require_alive(session, args)
        status = fetch_status(session, args) or {}
        if args.truth and not is_simulated(status):
            raise CommandFailed("--truth needs the simulated base (robotd --sim)")
        reply = query_config(session, args)
        geometry = geometry_values(reply, COUNTS_PER_REV, GEOMETRY_FLAGS)
        cap = positive_number(controller_table(reply), "max_wheel_speed")
        if cap is not None and args.max_speed > cap:
            # The spin's bound is no target, but the daemon bounds it as one: "target 8.0 is
            # beyond max_wheel_speed" had named a target the user never gave.
            print(f"--max-speed {args.max_speed:g} lowered to robotd's max_wheel_speed "
                  f"{cap:g} rad/s", file=sys.stderr)
            args.max_speed = cap
        cpr = min(geometry[name] for name in COUNTS_PER_REV)
        threshold = max(8.0, 0.02 * cpr)
        with Watch(session, args) as watch:
            refuse_while_driving(watch)
            try:
                spins = [_measure(session, args, watch, i, s) for i, s in enumerate(SIDES)]
            except Overspeed as exc:
                diag = Diagnosis(False, ["a wheel turned faster than expected"],
                                 notes=[f"{exc}: check the motor supply and --max-speed "
                                        "(at most robotd's max_wheel_speed)"])
                spins = []
        if spins:
            diag = diagnose(spins, geometry, threshold)
        if diag.ok:
            # robotd's own verdict (safety.require_wiring_check) counts the counts while each
            # spin runs, this one until the wheel settled: a spin near the dead band could
            # pass here and leave motion refused, with "wiring OK" said.
            lock = (fetch_status(session, args) or {}).get("motion_lock")
            if lock:
                diag.ok = False
                diag.faults.append("not counted by robotd")
                diag.notes.append(f"robotd did not count this check ({lock}): a spin moved "
                                  f"fewer than {threshold:g} counts while it ran; raise --pwm "
                                  "or --duration")
    if args.json:
        print(json.dumps({**diag.as_dict(), "port": status.get("link", {}).get("port"),
                          "spins": [{"driven": s.driven, "counts": list(s.counts),
                                     "seen": None if s.seen is None else str(s.seen)}
                                    for s in spins]}))
    else:
        _print(diag)
    return EXIT_OK if diag.ok else EXIT_FAILED


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="wiring check: is each motor and encoder on its side, in its sign?",
        description="Spin each wheel briefly at a low PWM (robot on blocks, or free to move "
        "a few cm) and tell from the encoders and what you saw whether a motor or encoder is "
        "dead, inverted or swapped; prints the config lines that fix it. Exit 0: right.",
    )
    p.add_argument("--pwm", type=_check_pwm, default=60.0,
                   help=f"PWM of each spin (default 60, at most {MAX_CHECK_PWM})")
    p.add_argument("--duration", type=at_most(3.0, "s"), default=0.5,
                   help="s per spin (default 0.5, at most 3)")
    p.add_argument("--max-speed", type=at_most(100.0, "rad/s"), default=8.0,
                   help="rad/s: the daemon stops a wheel turning faster (default 8; at most "
                   "its max_wheel_speed)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--answers", type=_answers, default=None, metavar="LEFT,RIGHT",
                     help=f"what turned in each spin, for scripts: {ANSWER_HELP}, or ?")
    how.add_argument("--truth", action="store_true",
                     help="robotd --sim: take what turned from robot/<name>/sim/truth")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_check)
