"""robotctl entry point: global options and the sub-command registry.

Each sub-command lives in its own module exposing ``register(subparsers)``; the module adds
its parser(s) and sets ``func`` to a handler ``(args) -> int``. Handlers import heavy
libraries (zenoh, matplotlib, mcap) themselves so ``robotctl --help`` and light commands
start fast.

Exit codes (DESIGN.md): 0 success, 1 the asked thing failed, 2 wrong usage.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# Modules providing sub-commands, in the order they appear in --help.
COMMAND_MODULES: tuple[str, ...] = (
    "robotctl.cmd_live",
    "robotctl.cmd_safety",
    "robotctl.cmd_tune",
    "robotctl.cmd_check",
    "robotctl.cmd_calibrate",
    "robotctl.cmd_logs",
    "robotctl.cmd_sim",
)

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class UsageError(Exception):
    """Raised by a handler for wrong usage that argparse could not catch (exit code 2)."""


class CommandFailed(Exception):
    """Raised by a handler when the asked thing failed (exit code 1); str() says what and where
    (an unreachable daemon, a bad log file)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robotctl",
        description="Talk to a robotd daemon over Zenoh, and work with its MCAP logs.",
    )
    parser.add_argument("--name", default="bot", help="robot name (key prefix robot/<name>/)")
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447); repeatable",
    )
    parser.add_argument(
        "--zenoh-config", default=None, metavar="FILE", help="Zenoh JSON5 config file"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a command module not written yet
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"robotctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CommandFailed as exc:
        print(f"robotctl: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
