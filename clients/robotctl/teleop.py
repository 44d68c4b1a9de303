"""Keyboard driving in a terminal: arrows or WASD, space stops, q quits.

The key handling is a pure state machine (`TeleopState.press`) so it can be tested without a
terminal; `run_teleop` is the shell: raw tty, a 10 Hz re-send loop, zero velocity on exit.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass, replace

from robotctl.session import key, open_session, put_json, require_alive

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


def render(state: TeleopState, name: str) -> str:
    return (
        f"\r\x1b[K{name}: v={state.linear:+.2f} m/s  w={state.angular:+.2f} rad/s  "
        f"step {state.linear_step:.3g} m/s, {state.angular_step:.3g} rad/s   [{HELP}]"
    )


def run_teleop(args: argparse.Namespace) -> int:
    state = TeleopState(linear_step=args.linear_step, angular_step=args.angular_step)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    with open_session(args) as session:
        require_alive(session, args)
        try:
            tty.setcbreak(fd)
            next_send = time.monotonic()
            keys = KeyReader()
            while not state.quit:
                ready, _, _ = select.select([fd], [], [], max(0.0, next_send - time.monotonic()))
                if ready:
                    for action in keys.feed(os.read(fd, 64).decode("utf-8", "ignore")):
                        state = state.press(action)
                if time.monotonic() >= next_send:
                    put_json(session, key(args, "cmd_vel"),
                             {"linear": state.linear, "angular": state.angular})
                    sys.stdout.write(render(state, args.name))
                    sys.stdout.flush()
                    next_send += 0.1
        except KeyboardInterrupt:
            pass
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            for _ in range(3):
                put_json(session, key(args, "cmd_vel"), {"linear": 0.0, "angular": 0.0})
            sys.stdout.write("\nstopped\n")
    return 0
