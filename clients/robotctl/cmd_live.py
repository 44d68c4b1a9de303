"""Live robotctl commands: status, echo, cmd-vel, teleop, goto, stop, gains, list.

goto lives in cmd_goto (registered here, in its place among these), teleop in teleop.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from typing import Any

from robotctl.argtypes import bus_key, finite, positive
from robotctl.cli import EXIT_OK, UsageError
from robotctl.confirm import CONFIRM_TIMEOUT_S, Watch
from robotctl.session import (
    Unreachable,
    alive_robots,
    fail,
    key,
    open_session,
    put_json,
    require_alive,
)
from robotd.contract import KEYS

RESEND_PERIOD_S = 0.1  # well inside the daemon's 0.5 s cmd_vel deadman
STATUS_WAIT_S = 1.2  # status is published at 1 Hz
CONFIG_TIMEOUT_S = 1.0  # the daemon answers a change once its next control tick applied it


def count(text: str) -> int:
    """A number of messages, >= 1 (0 or less would end echo at once, saying nothing)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1: {text!r}")
    return value


def _decode(sample: Any) -> Any:
    raw = sample.payload.to_bytes()
    try:
        return json.loads(raw)
    except ValueError:
        return raw.decode("utf-8", "replace")


def _latest(session: Any, key_expr: str, wait: float) -> Any | None:
    """The next message on a key within `wait` seconds, or None."""
    inbox: queue.Queue[Any] = queue.Queue()
    sub = session.declare_subscriber(key_expr, lambda s: inbox.put(_decode(s)))
    try:
        return inbox.get(timeout=wait)
    except queue.Empty:
        return None
    finally:
        sub.undeclare()


class NoAnswer(ValueError):
    """A queryable took the query but no reply came within the timeout: the daemon may be
    slow, not refusing, and a change it was asked for may still be applied. A ValueError, so
    that callers that do not tell it apart yet still catch it."""


ZENOH_TIMEOUT = b"Timeout"
"""The payload of the error reply Zenoh makes itself when a query's timeout runs out."""


def _is_zenoh_timeout(reply: Any) -> bool:
    """Whether an error reply is Zenoh's "no reply in time" rather than the queryable's own
    reply_err (which may say anything, "Timeout" too). Zenoh makes it in two places: this
    session's timer (no replier_id at all), or the query clean-up of the routing node in
    between (the robotd it runs in, or a router), which names its runtime, entity 0, as the
    replier; a queryable's replies name the queryable, an entity above 0."""
    if reply.err.payload.to_bytes() != ZENOH_TIMEOUT:
        return False
    replier = reply.replier_id
    return replier is None or replier.eid == 0


def _query_json(session: Any, key_expr: str, payload: Any = None, timeout: float = 1.0) -> Any:
    """One reply of a query; raises Unreachable when no queryable gave any reply (none there,
    or it dropped the query), NoAnswer when one took it but did not reply within `timeout`,
    ValueError on the queryable's reply_err or a reply that is not JSON."""
    kwargs: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = json.dumps(payload)
    for reply in session.get(key_expr, **kwargs):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())  # not JSON: a ValueError too
        if _is_zenoh_timeout(reply):
            raise NoAnswer(f"no answer from {key_expr} within {timeout:g} s")
        raise ValueError(reply.err.payload.to_bytes().decode("utf-8", "replace"))
    raise Unreachable(f"no reply from {key_expr} within {timeout} s")


def fetch_status(session: Any, args: argparse.Namespace) -> dict[str, Any] | None:
    """The daemon's status: asked for directly, else the next 1 Hz publication."""
    try:
        status = _query_json(session, key(args, "status"), timeout=0.5)
    except (Unreachable, ValueError):
        status = _latest(session, key(args, "status"), STATUS_WAIT_S)
    return status if isinstance(status, dict) else None  # a reply of another shape: none


# ---------------------------------------------------------------------------- status, list


def _number(value: Any) -> float | None:
    """A finite number from a daemon's message, else None (a robot on the bus that sends odd
    values must not break the display of the others)."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _num(value: Any, spec: str, scale: float = 1.0) -> str:
    """:func:`_number` as `spec`, or "?"."""
    number = _number(value)
    return "?" if number is None else format(number * scale, spec)


def _fmt_pose(odom: Any) -> str:
    if not isinstance(odom, dict) or not odom:
        return "pose ?"
    return (
        f"x={_num(odom.get('x'), '+.3f')} m y={_num(odom.get('y'), '+.3f')} m "
        f"theta={_num(odom.get('theta'), '+.1f', 180.0 / math.pi)} deg "
        f"v={_num(odom.get('v'), '+.3f')} m/s w={_num(odom.get('w'), '+.3f')} rad/s"
    )


def _fmt_firmware(firmware: Any, link: Any) -> str:
    """The firmware of the device's newest Hello: with its protocol when it is not this
    host's, as the last seen while the link is down, with how telemetry comes while it is up."""
    if not isinstance(link, dict):
        return str(firmware)
    if link.get("compatible") is False:  # the device to reflash (or robotd to update)
        return f"{firmware} (protocol {link.get('protocol', '?')}: incompatible)"
    if link.get("state") != "up":
        return "none seen yet" if firmware is None else f"{firmware} (last seen)"
    how = "one batch per tick" if link.get("batches") else "one frame per sample"
    period = link.get("telemetry_period_ms")
    every = f", every {period} ms" if period is not None else ""
    return f"{firmware}  telemetry {how}{every}"


def _fmt_log(log: dict[str, Any]) -> str:
    """The logger's state: the file written while it is ok, else why not (a file left behind
    when logging went off is not being written)."""
    state = log.get("state")
    if state == "ok":
        return f"ok {log.get('file')} dropped {log.get('dropped')}"
    error = log.get("error")
    return f"{state}{f': {error}' if error else ''}; dropped {log.get('dropped')}"


def format_status(name: str, status: dict[str, Any], odom: dict[str, Any] | None) -> list[str]:
    """Human-readable lines of one status message (and the latest odom)."""
    link = status.get("link")
    if isinstance(link, dict):
        link_text = f"{link.get('state', '?')} {link.get('port', '')} ({link.get('reason', '')})"
    else:
        link_text = str(link)
    lines = [
        f"robot     {name}  mode {status.get('mode', '?')}  sim {status.get('sim', '?')}",
        f"link      {link_text}",
        f"firmware  {_fmt_firmware(status.get('firmware', '?'), link)}",
        f"pose      {_fmt_pose(odom)}",
    ]
    loop = status.get("loop")
    if isinstance(loop, dict):
        late = loop.get("lateness")
        late = late if isinstance(late, dict) else {}
        lines.append(
            f"loop      period {loop.get('period')} s, ticks {loop.get('ticks')}, "
            f"late {loop.get('late')}, missed {loop.get('missed')}, lateness p50 "
            f"{_num(late.get('p50_ms'), '.2f')} ms p99 {_num(late.get('p99_ms'), '.2f')} ms"
        )
    errors = status.get("errors")
    if isinstance(errors, dict):
        lines.append(f"rejected  {errors.get('rejected_total', 0)} {errors.get('rejected', {})}")
    if isinstance(link, dict) and isinstance(link.get("detail"), dict):
        d = link["detail"]
        lines.append(
            "serial    "
            + ", ".join(
                f"{k} {d[k]}" for k in ("crc_errors", "frames_missing", "reconnects") if k in d
            )
        )
    log = status.get("log")
    if isinstance(log, dict):
        lines.append(f"log       {_fmt_log(log)}")
    if status.get("goal"):
        lines.append(f"goal      {json.dumps(status['goal'])}")
    estop = status.get("estop")
    if isinstance(estop, dict) and estop.get("latched"):
        lines.append(f"e-stop    LATCHED by {estop.get('source')} ({estop.get('reason')}): "
                     "robotctl release to clear")
    motion_lock = status.get("motion_lock")
    if motion_lock:  # every cmd_vel and goal is refused with this text
        lines.append(f"motion    LOCKED: {motion_lock}")
    twins = status.get("twins")
    if twins:
        lines.append(f"twins     another robotd of this name is master too: {twins}; stop one")
    return lines


def cmd_status(args: argparse.Namespace) -> int:
    with open_session(args) as session:
        require_alive(session, args)
        status = fetch_status(session, args)
        odom = _latest(session, key(args, "odom"), 0.5)
    if status is None:
        return fail(f"robotd '{args.name}' is alive but published no status")
    if args.json:
        print(json.dumps({"status": status, "odom": odom}))
        return EXIT_OK
    for line in format_status(args.name, status, odom):
        print(line)
    return EXIT_OK


def cmd_list(args: argparse.Namespace) -> int:
    with open_session(args) as session:
        names = alive_robots(session)
        rows = []
        for name in names:
            ns = argparse.Namespace(**{**vars(args), "name": name})
            rows.append({"name": name, "status": fetch_status(session, ns)})
    if args.json:
        print(json.dumps(rows))
        return EXIT_OK
    if not rows:
        print("no robot alive on the bus")
        return EXIT_OK
    for row in rows:
        st = row["status"] or {}
        link = st.get("link", "?")
        link_state = link.get("state", "?") if isinstance(link, dict) else link
        estop = st.get("estop")
        latched = " E-STOP" if isinstance(estop, dict) and estop.get("latched") else ""
        twins = " TWINS" if st.get("twins") else ""
        print(f"{row['name']:<16} mode={st.get('mode', '?')!s:<10} link={link_state!s:<6} "
              f"firmware={st.get('firmware', '?')}{latched}{twins}")
    return EXIT_OK


# ---------------------------------------------------------------------------- echo


def cmd_echo(args: argparse.Namespace) -> int:
    # KEY is a bus_key: no wildcards (sim/truth and tune/alive, which its help offers, had
    # been refused as patterns)
    inbox: queue.Queue[Any] = queue.Queue()
    with open_session(args) as session:
        require_alive(session, args)
        sub = session.declare_subscriber(key(args, args.key), lambda s: inbox.put(_decode(s)))
        try:
            seen = 0
            deadline = time.monotonic() + args.timeout if args.timeout else None
            while args.count is None or seen < args.count:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                try:
                    message = inbox.get(timeout=0.2 if left is None else min(0.2, left))
                except queue.Empty:
                    continue
                seen += 1
                if args.json:
                    print(json.dumps(message), flush=True)
                else:
                    print(f"--- {args.key}\n{json.dumps(message, indent=2)}", flush=True)
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()
    if args.count is not None and seen < args.count:
        return fail(f"got {seen} of {args.count} messages on {key(args, args.key)}")
    return EXIT_OK


# ---------------------------------------------------------------------------- driving


def send_zero(session: Any, args: argparse.Namespace) -> None:
    for _ in range(3):  # a lost sample must not leave the robot driving until the deadman
        put_json(session, key(args, "cmd_vel"), {"linear": 0.0, "angular": 0.0})


def cmd_cmd_vel(args: argparse.Namespace) -> int:
    payload = {"linear": args.linear, "angular": args.angular}

    def obeyed(odom: dict[str, Any]) -> bool:
        return (odom.get("mode") in ("velocity", "idle") and odom.get("cmd_v") == args.linear
                and odom.get("cmd_w") == args.angular)

    with open_session(args) as session:
        require_alive(session, args)
        start = time.monotonic()
        confirmed = False
        try:
            with Watch(session, key(args, "")) as watch:
                tick = 0
                while args.duration is None or time.monotonic() - start < args.duration:
                    put_json(session, key(args, "cmd_vel"), payload)
                    tick += 1
                    time.sleep(max(0.0, start + tick * RESEND_PERIOD_S - time.monotonic()))
                    refused = watch.refusal("cmd_vel")
                    if refused is not None:
                        return fail(f"{args.name} refused the command: {refused}")
                    odom = watch.drain_odom()
                    confirmed = confirmed or (odom is not None and obeyed(odom))
                    if not confirmed and time.monotonic() - start > CONFIRM_TIMEOUT_S:
                        return fail(watch.until(obeyed, "cmd_vel", timeout=0.0) or "")
                    if confirmed and watch.silent_for() > CONFIRM_TIMEOUT_S:
                        return fail(f"{args.name} stopped publishing odometry: the daemon is "
                                    "gone or the bus broke; the robot stops by its deadman")
                if not confirmed:  # a duration shorter than the first odometry
                    why = watch.until(obeyed, "cmd_vel")
                    if why is not None:
                        return fail(why)
        except KeyboardInterrupt:
            pass
        finally:
            send_zero(session, args)
    return EXIT_OK


def cmd_stop(args: argparse.Namespace) -> int:
    with open_session(args) as session:
        require_alive(session, args)
        put_json(session, key(args, "stop"), {})
    print(f"stop sent to {args.name}")
    return EXIT_OK


# ---------------------------------------------------------------------------- gains

WHEELS = ("left", "right")
GAIN_NAMES = ("kp", "ki", "kd")


def parse_gain_assignments(items: list[str]) -> dict[str, float]:
    gains: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in GAIN_NAMES:
            raise UsageError(f"expected kp=.., ki=.. or kd=.., got {item!r}")
        try:
            gains[name] = finite(value)
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"{name}: {exc}") from None
    if not gains:
        raise UsageError("give at least one of kp=.. ki=.. kd=..")
    return gains


def pid_section(reply: Any) -> dict[str, Any]:
    """The per-wheel PID parameters in a `config` reply ({"revision", "config": {...}});
    empty for a reply of another shape."""
    if not isinstance(reply, dict):
        return {}
    config = reply.get("config", reply)
    controller = config.get("controller", {}) if isinstance(config, dict) else {}
    pids = {w: controller.get(f"pid_{w}") for w in WHEELS}
    return pids if all(isinstance(v, dict) for v in pids.values()) else {}


def gains_change(wheel: str, gains: dict[str, float]) -> dict[str, Any]:
    """The `config` query payload that changes the gains of one or both wheels."""
    wheels = WHEELS if wheel == "both" else (wheel,)
    return {"controller": {f"pid_{w}": dict(gains) for w in wheels}}


def cmd_gains(args: argparse.Namespace) -> int:
    change = None
    if args.gains_action == "set":  # usage errors before any network wait
        change = gains_change(args.wheel, parse_gain_assignments(args.assignments))
    with open_session(args) as session:
        require_alive(session, args)
        if change is None:
            try:
                config = _query_json(session, key(args, "config"), timeout=CONFIG_TIMEOUT_S)
            except ValueError as exc:
                return fail(f"no readable config from {args.name}: {exc}")
        else:
            try:
                config = _query_json(session, key(args, "config"), payload=change,
                                     timeout=CONFIG_TIMEOUT_S)
            except NoAnswer:  # taken, not refused: a slow daemon may still apply it
                return fail(f"no answer from robotd '{args.name}' within {CONFIG_TIMEOUT_S:g} s:"
                            " the gain change may or may not be applied; `robotctl gains get`"
                            " tells")
            except json.JSONDecodeError as exc:  # an answer, but not one we can read
                return fail(f"the reply to the gain change is not JSON ({exc}): it may or "
                            "may not have been applied; `robotctl gains get` says")
            except ValueError as exc:
                return fail(f"gain change refused: {exc}")
    pids = pid_section(config)
    if not pids:
        return fail(f"no PID gains in the config reply of {args.name}")
    if args.json:
        print(json.dumps(pids or config))
        return EXIT_OK
    for wheel, params in pids.items():
        shown = " ".join(f"{g}={params.get(g)}" for g in GAIN_NAMES)
        print(f"{wheel:<6} {shown}")
    return EXIT_OK


# ---------------------------------------------------------------------------- register


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="one look at the robot")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("echo", help="print live messages of one bus key")
    echoable = ", ".join(k.name for k in KEYS if k.direction in ("in", "out"))
    p.add_argument("key", type=bus_key, help=f"bus key, e.g. {echoable}")
    p.add_argument("--json", action="store_true", help="one JSON document per line")
    p.add_argument("--count", type=count, default=None, help="stop after N (>= 1) messages")
    p.add_argument("--timeout", type=positive, default=None, help="stop after S seconds")
    p.set_defaults(func=cmd_echo)

    p = sub.add_parser("cmd-vel", help="drive with a body velocity (holds the deadman)")
    p.add_argument("linear", type=finite, metavar="V", help="linear velocity, m/s")
    p.add_argument("angular", type=finite, metavar="W", help="angular velocity, rad/s")
    p.add_argument("--duration", type=positive, default=None, help="seconds, then stop")
    p.set_defaults(func=cmd_cmd_vel)

    p = sub.add_parser("teleop", help="drive from the keyboard (arrows/WASD, space, q)")
    p.add_argument("--linear-step", type=positive, default=0.05, help="m/s per key press")
    p.add_argument("--angular-step", type=positive, default=0.25, help="rad/s per key press")
    p.set_defaults(func=_teleop)

    from robotctl import cmd_goto  # here, not at the top: cmd_goto imports this module

    cmd_goto.add_parser(sub)

    p = sub.add_parser("stop", help="stop now and drop the goal")
    p.set_defaults(func=cmd_stop)

    p = sub.add_parser("gains", help="read or change the wheel PID gains")
    gsub = p.add_subparsers(dest="gains_action", metavar="ACTION")
    gsub.required = True
    g = gsub.add_parser("get", help="print the live gains")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_gains)
    g = gsub.add_parser("set", help="change gains: gains set left|right|both kp=.. ki=.. kd=..")
    g.add_argument("wheel", choices=("left", "right", "both"))
    g.add_argument("assignments", nargs="+", metavar="GAIN=VALUE")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_gains)

    p = sub.add_parser("list", help="every robot alive on the bus")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_list)


def _teleop(args: argparse.Namespace) -> int:
    from robotctl.teleop import run_teleop

    if not sys.stdin.isatty():
        raise UsageError("teleop needs a terminal (run it in a terminal, ssh -t or tmux)")
    return run_teleop(args)
