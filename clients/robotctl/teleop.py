"""Keyboard driving in a terminal: arrows or WASD, space stops, q quits.

The key handling is a pure state machine (`TeleopState.press`) so it can be tested without a
terminal; `run_teleop` is the shell: raw tty, a 10 Hz re-send loop, zero velocity on exit.
What the daemon does with the commands (`RobotView`, from its ``odom`` and ``events``) is shown
beside what teleop asks for: a put succeeds whether the daemon obeys or not, and the daemon
refuses cmd_vel while its e-stop is latched and limits it to its own maxima.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import queue
import select
import sys
import termios
import time
import tty
import unicodedata
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

from robotctl.cli import EXIT_FAILED, EXIT_OK
from robotctl.cmd_live import _number
from robotctl.confirm import CONFIRM_TIMEOUT_S, Watch
from robotctl.live_config import controller_section, positive_number
from robotctl.session import Unreachable, fail, key, open_session, put_json, require_alive

# Escape sequences of the arrow keys (normal and application cursor mode, as tmux sends).
ARROWS = {
    "\x1b[A": "up", "\x1bOA": "up",
    "\x1b[B": "down", "\x1bOB": "down",
    "\x1b[C": "right", "\x1bOC": "right",
    "\x1b[D": "left", "\x1bOD": "left",
}
KEYS = {"w": "up", "s": "down", "a": "left", "d": "right", " ": "zero", "q": "quit",
        "\x03": "quit", "+": "faster", "=": "faster", "-": "slower"}

HELP = "arrows/WASD drive  space stop  +/- step size  q quit"


@dataclass(frozen=True)
class TeleopState:
    linear: float = 0.0
    angular: float = 0.0
    linear_step: float = 0.05
    angular_step: float = 0.25
    max_linear: float = 1.0
    max_angular: float = 4.0
    quit: bool = False

    def press(self, action: str) -> TeleopState:
        def clamp(v: float, lim: float) -> float:
            return round(max(-lim, min(lim, v)), 6)

        if action == "up":
            return replace(self, linear=clamp(self.linear + self.linear_step, self.max_linear))
        if action == "down":
            return replace(self, linear=clamp(self.linear - self.linear_step, self.max_linear))
        if action == "left":  # counter-clockwise is positive (REP-103)
            return replace(self, angular=clamp(self.angular + self.angular_step, self.max_angular))
        if action == "right":
            return replace(self, angular=clamp(self.angular - self.angular_step, self.max_angular))
        if action == "zero":
            return replace(self, linear=0.0, angular=0.0)
        if action in ("faster", "slower"):
            factor = 2.0 if action == "faster" else 0.5
            return replace(
                self,
                linear_step=self.linear_step * factor,
                angular_step=self.angular_step * factor,
            )
        if action == "quit":
            return replace(self, linear=0.0, angular=0.0, quit=True)
        return self


class KeyReader:
    """Actions from terminal input, read by read (sans-I/O: feed text, get actions).

    Escape sequences are taken whole and only the plain arrows act: a modified arrow
    (``ESC [ 1 ; 5 A``), an F-key (``ESC O S``) or any other sequence is ignored, where its last
    letter had counted as a WASD key (Ctrl+Up turned left, F4 drove backwards). A sequence cut
    between two reads waits for the rest; an ESC followed by anything but ``[`` or ``O`` is a
    lone Escape, and the key after it counts (a stop typed after it is never swallowed).
    """

    def __init__(self) -> None:
        self._pending = ""

    def feed(self, data: str) -> list[str]:
        text, self._pending = self._pending + data, ""
        actions: list[str] = []
        i = 0
        while i < len(text):
            if text[i] != "\x1b":
                action = KEYS.get(text[i].lower())
                if action is not None:
                    actions.append(action)
                i += 1
                continue
            end = _sequence_end(text, i)
            if end is None:  # cut short by the read: the rest comes with the next one
                self._pending = text[i:]
                break
            action = ARROWS.get(text[i:end])
            if action is not None:
                actions.append(action)
            i = end
        return actions


def _sequence_end(text: str, i: int) -> int | None:
    """The end of the escape sequence starting at ``text[i]`` (ESC), None if incomplete."""
    if i + 1 >= len(text):
        return None
    kind = text[i + 1]
    if kind == "O":  # SS3: one final character
        return i + 3 if i + 2 < len(text) else None
    if kind != "[":
        return i + 1  # a lone Escape: the next character is a key of its own
    if text[i + 2 : i + 3] == "[":  # the Linux console's F1-F5: ESC [ [ A .. E
        return i + 4 if i + 3 < len(text) else None
    j = i + 2
    while j < len(text) and not "\x40" <= text[j] <= "\x7e":  # CSI: params, then a final
        j += 1
    return j + 1 if j < len(text) else None


REFUSAL_PREFIX = "cmd_vel rejected: "  # how the daemon words an event of kind rejected
RECENT_SENDS = 5
"""Commands remembered as teleop's own (0.5 s of sends): odometry lags the newest by a tick."""
IDLE_ZEROS = 3
"""Zero commands sent once the speed is back at 0; then none until a key is pressed (the space
bar too: a stop). A stream of zeros while teleop stood open ended any other source's goal as
it started and kept every lower source refused."""


@dataclass(frozen=True)
class RobotView:
    """What the daemon says it does: its latest odom, and a refusal of cmd_vel that stands.

    A refusal stands until an odom stamped after it shows the daemon in velocity mode obeying
    a command teleop sent; the two come on separate subscriptions, so their order is taken
    from the daemon's stamps (both its Unix time), not from when they arrived here.
    """

    odom: dict[str, Any] | None = None
    refused: str | None = None
    refused_at: float = -math.inf
    silent_s: float = 0.0  # seconds without odometry, when longer than the confirmation bound

    def refusal(self, event: dict[str, Any]) -> RobotView:
        if event.get("kind") != "rejected" or event.get("key") != "cmd_vel":
            return self
        text = _printable(str(event.get("text", "")))
        text = text.removeprefix(REFUSAL_PREFIX) or "no reason given"
        stamp = _number(event.get("stamp"))
        return replace(self, refused=text,
                       refused_at=self.refused_at if stamp is None else max(self.refused_at, stamp))

    def seen(self, odom: dict[str, Any], sent: set[tuple[float, float]]) -> RobotView:
        view = replace(self, odom=odom, silent_s=0.0)
        stamp = _number(odom.get("stamp"))
        after = stamp is None or stamp > self.refused_at  # unstamped: no order, never stuck
        obeying = (odom.get("mode") in ("velocity", "idle")
                   and (_number(odom.get("cmd_v")), _number(odom.get("cmd_w"))) in sent)
        if self.refused is not None and obeying and after:
            view = replace(view, refused=None, refused_at=-math.inf)
        return view

    def gone(self, silent_s: float) -> RobotView:
        return replace(self, silent_s=silent_s)


def _printable(text: str) -> str:
    """Text from the bus as a terminal line may show it: an escape or a newline from another
    publisher had cleared teleop's screen and broken its redraw in place."""
    return "".join("?" if unicodedata.category(c)[0] == "C" else c for c in text)


def _speed(value: Any) -> str:
    number = _number(value)
    return "?" if number is None else f"{round(number, 2) + 0.0:+.2f}"  # no "-0.00" at rest


def render_line(state: TeleopState, name: str, view: RobotView) -> str:
    """The status line, without the redraw prefix: asked for, refused, what the robot does.

    The refusal comes before the robot's part so that a narrow terminal, which cuts the line,
    still shows it; the step sizes, least needed, give way to it."""
    parts = [f"{name}: v={state.linear:+.2f} m/s  w={state.angular:+.2f} rad/s"]
    if view.refused is not None:
        parts.append(f"REFUSED: {view.refused}")
    odom = view.odom
    if view.silent_s:
        parts.append(f"robot: no odometry for {view.silent_s:.0f} s")
    elif odom is None:
        parts.append("robot ?")
    else:  # after the daemon's limiter: what the wheels are asked for
        parts.append(f"robot {_printable(str(odom.get('mode', '?')))} "
                     f"v={_speed(odom.get('limited_v'))} "
                     f"w={_speed(odom.get('limited_w'))}")
    if view.refused is None:
        parts.append(f"step {state.linear_step:.3g} m/s, {state.angular_step:.3g} rad/s")
    return "  ".join(parts)


def render(state: TeleopState, name: str, view: RobotView, columns: int = 0) -> str:
    """The redraw of the status line, cut to ``columns`` (0: not known): a line that wraps
    could not be redrawn in place with a carriage return."""
    line = render_line(state, name, view)
    if columns > 1:
        line = line[: columns - 1]
    return f"\r\x1b[K{line}"


def _columns() -> int:
    try:
        return os.get_terminal_size(sys.stdout.fileno()).columns
    except OSError:
        return 0


def _follow(view: RobotView, watch: Watch, sent: set[tuple[float, float]]) -> RobotView:
    """``view`` updated with everything the daemon published since the last call. The events
    are read here, not with ``Watch.refusal``, as their stamps are needed (see RobotView)."""
    while True:
        try:
            view = view.refusal(watch.events.get_nowait())
        except queue.Empty:
            break
    odom = watch.drain_odom()
    if watch.silent_for() > CONFIRM_TIMEOUT_S:  # the daemon gone, or the bus broken
        return view.gone(watch.silent_for())
    return view if odom is None else view.seen(odom, sent)


def within_daemon_limits(state: TeleopState, config: Any) -> TeleopState:
    """Teleop's maxima no higher than the daemon's velocity limits (its ``config`` reply):
    asked beyond them, "s" or "down" had changed nothing the robot did until the asked
    speed came back under the daemon's limit. Kept as they are where the reply has none."""
    limits = controller_section(config, "limits")
    out = state
    for axis, name in (("linear", "max_linear"), ("angular", "max_angular")):
        top = positive_number(limits.get(axis) if limits is not None else None, "max_velocity")
        if top is not None:
            out = replace(out, **{name: min(getattr(state, name), top)})
    return out


def run_teleop(args: argparse.Namespace) -> int:
    from robotctl.cmd_live import _query_json

    state = TeleopState(linear_step=args.linear_step, angular_step=args.angular_step)
    view = RobotView()
    sent: deque[tuple[float, float]] = deque(maxlen=RECENT_SENDS)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    with open_session(args) as session, Watch(session, key(args, "")) as watch:
        require_alive(session, args)
        with contextlib.suppress(Unreachable, ValueError):  # no config: teleop's own maxima
            state = within_daemon_limits(state, _query_json(session, key(args, "config"),
                                                            timeout=1.0))
        try:
            tty.setcbreak(fd)
            # Once, and only now: a key typed on seeing it must find the terminal in cbreak
            # mode (it is read at once, not echoed and held for a newline).
            sys.stdout.write(f"{HELP}\n")
            next_send = time.monotonic()
            keys = KeyReader()
            zeros = 0  # zero commands sent in a row
            while not state.quit:
                ready, _, _ = select.select([fd], [], [], max(0.0, next_send - time.monotonic()))
                if ready:
                    for action in keys.feed(os.read(fd, 64).decode("utf-8", "ignore")):
                        state = state.press(action)
                        zeros = 0  # a key is heard: its speed is sent, a zero one too
                if time.monotonic() >= next_send:
                    zeros = zeros + 1 if (state.linear, state.angular) == (0.0, 0.0) else 0
                    if zeros <= IDLE_ZEROS:
                        put_json(session, key(args, "cmd_vel"),
                                 {"linear": state.linear, "angular": state.angular})
                        sent.append((state.linear, state.angular))
                    view = _follow(view, watch, set(sent))
                    sys.stdout.write(render(state, args.name, view, _columns()))
                    sys.stdout.flush()
                    next_send += 0.1
        except KeyboardInterrupt:
            pass
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            for _ in range(3):
                put_json(session, key(args, "cmd_vel"), {"linear": 0.0, "angular": 0.0})
            sys.stdout.write("\nstopped\n")
    if view.refused is not None:  # the user may have missed the status line: say it again
        fail(f"{args.name} refused cmd_vel until teleop ended: {view.refused}")
        return EXIT_FAILED
    return EXIT_OK
