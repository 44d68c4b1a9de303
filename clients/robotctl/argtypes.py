"""argparse types shared by the sub-commands: a wrong number is wrong usage (exit 2)."""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

from robotd.contract import ROBOT_NAME_PATTERN


def finite(text: str) -> float:
    """A finite float (NaN and infinities are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return value


def positive(text: str) -> float:
    value = finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def non_negative(text: str) -> float:
    value = finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return value


def at_most(limit: float, unit: str = "", *, zero: bool = False) -> Callable[[str], float]:
    """A number > 0 (>= 0 with ``zero``) and at most ``limit``: a bound of robotd's own is
    checked before anything drives (exit 2), not refused by the daemon afterwards."""

    def parse(text: str) -> float:
        value = non_negative(text) if zero else positive(text)
        if value > limit:
            raise argparse.ArgumentTypeError(
                f"must be <= {limit:g}{' ' + unit if unit else ''}: {text!r}")
        return value

    return parse


def fraction(text: str) -> float:
    value = finite(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction in [0, 1]: {text!r}")
    return value


def is_robot_name(text: str) -> bool:
    """A robot's name as the daemon accepts it: a wildcard (``*``) or a ``/`` would address
    other robots' keys, or none."""
    return re.fullmatch(ROBOT_NAME_PATTERN, text) is not None


def robot_name(text: str) -> str:
    """:func:`is_robot_name`, as an argument type."""
    if not is_robot_name(text):
        raise argparse.ArgumentTypeError(
            f"not a robot name: {text!r} (1-64 of A-Z a-z 0-9 _ -)")
    return text


def bus_key(text: str) -> str:
    """A key under robot/<name>/: chunks of A-Z a-z 0-9 _ - separated by ``/``."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*", text):
        raise argparse.ArgumentTypeError(
            f"not a bus key: {text!r} (e.g. odom, sim/truth; no wildcards)")
    return text


def png_path(path: str) -> str:
    """Where a plot goes, checked before anything runs (an experiment, the robot driving),
    so that its results are not lost to a bad path."""
    if Path(path).suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"a plot is a PNG (name ending .png): {path!r}")
    target = Path(path).expanduser().resolve()
    if not target.parent.is_dir():
        raise argparse.ArgumentTypeError(f"no such directory for the plot: {target.parent}")
    if target.exists() and not target.is_file():
        raise argparse.ArgumentTypeError(f"the plot's path is not a file: {path!r}")
    if not os.access(target.parent, os.W_OK) or (target.exists()
                                                 and not os.access(target, os.W_OK)):
        raise argparse.ArgumentTypeError(f"cannot write the plot there: {path!r}")
    return str(Path(path).expanduser())  # what was checked: "~/x.png" reached savefig as is
