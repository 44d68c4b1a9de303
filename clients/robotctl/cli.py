"""robotctl entry point: global options and the sub-command registry.

Each sub-command lives in its own module exposing ``register(subparsers)``; the module adds
its parser(s) and sets ``func`` to a handler ``(args) -> int``. Handlers import heavy
libraries (zenoh, matplotlib, mcap) themselves so ``robotctl --help`` and light commands
start fast.

Exit codes (docs/robotctl.md): 0 success, 1 the asked thing failed, 2 wrong usage.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from robotctl.argtypes import robot_name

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
    parser.add_argument("--name", default="bot", type=robot_name,
                        help="robot name (key prefix robot/<name>/)")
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
    # The command modules import this one (for the exceptions and exit codes): import them
    # here, when the parser is built, not at the top.
    from robotctl import (
        cmd_calibrate,
        cmd_check,
        cmd_live,
        cmd_logs,
        cmd_safety,
        cmd_sim,
        cmd_tune,
    )

    # In the order they appear in --help.
    for module in (cmd_live, cmd_safety, cmd_tune, cmd_check, cmd_calibrate, cmd_logs, cmd_sim):
        module.register(sub)
    return parser


def _interrupted(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


# A terminal closed or an ssh session dropped (SIGHUP), a `kill` or a supervisor (SIGTERM):
# taken as Ctrl-C, so a command driving the robot (an experiment, a check, teleop, a goal
# with --wait) sends its stop before it goes; they had left an experiment running.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, _interrupted) for sig in STOP_SIGNALS}
    try:
        return int(args.func(args))
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"robotctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CommandFailed as exc:
        print(f"robotctl: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt as exc:  # one no command caught: it had ended without a word
        signame = f" ({exc})" if str(exc) else ""
        print(f"robotctl: interrupted{signame}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
