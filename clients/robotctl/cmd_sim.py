"""``robotctl sim``: run a simulated robot base on a pty by hand, until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from dataclasses import replace
from typing import Any

from robotctl.argtypes import finite, fraction
from robotctl.cli import EXIT_FAILED, EXIT_OK, UsageError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run a simulated robot base on a pty (prints its device path)",
        description="Start a simulated base (motors, encoders, firmware protocol) on a pty and "
        "run until Ctrl-C. Point robotd --port (or any serial program) at the printed path.",
    )
    p.add_argument("--link", metavar="PATH", help="also make a stable symlink PATH -> /dev/pts/N")
    p.add_argument("--radius", type=finite, default=None, help="wheel radius, m (0.033)")
    p.add_argument("--track", type=finite, default=None, help="wheel-to-wheel distance, m (0.16)")
    p.add_argument("--counts-per-rev", type=finite, default=None,
                   help="encoder counts per wheel revolution, as reported (374)")
    p.add_argument(
        "--gain",
        type=finite,
        default=None,
        help="wheel rad/s per PWM unit above the deadband (0.0911)",
    )
    p.add_argument(
        "--time-constant", type=finite, default=None, help="motor speed time constant, s (0.07)"
    )
    p.add_argument("--deadband", type=finite, default=None, help="PWM deadband (25)")
    p.add_argument("--supply", type=finite, default=None, help="supply voltage, V (12)")
    p.add_argument(
        "--encoder-noise",
        type=finite,
        default=None,
        help="encoder count noise std-dev per sample, counts (0)",
    )
    p.add_argument(
        "--corrupt",
        type=fraction,
        default=0.0,
        metavar="FRACTION",
        help="corrupt this fraction of bytes sent to the host",
    )
    p.add_argument(
        "--drop",
        type=fraction,
        default=0.0,
        metavar="FRACTION",
        help="drop this fraction of bytes sent to the host",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of fault and noise generators")
    p.add_argument(
        "--protocol-version",
        type=int,
        default=None,
        help="announce another protocol version (to test mismatch handling)",
    )
    p.add_argument(
        "--no-batches",
        action="store_true",
        help="behave as firmware 1.0.0: no telemetry batches, one Telemetry per sample",
    )
    p.set_defaults(func=handler)


def _params(args: argparse.Namespace) -> Any:
    from robotd.sim import EncoderParams, MotorParams, PlantParams
    from robotd.sim_ranges import FLAGS, RangeError

    motor: dict[str, float] = {}
    for arg, name in (
        ("gain", "gain"),
        ("time_constant", "time_constant"),
        ("deadband", "deadband"),
        ("supply", "supply_voltage"),
    ):
        if getattr(args, arg) is not None:
            motor[name] = getattr(args, arg)
    encoder: dict[str, Any] = {"seed": args.seed}
    if args.counts_per_rev is not None:
        encoder["counts_per_rev"] = args.counts_per_rev
    if args.encoder_noise is not None:
        encoder["noise_std"] = args.encoder_noise
    geometry = {k: getattr(args, k) for k in ("radius", "track") if getattr(args, k) is not None}
    try:
        m = MotorParams(**motor)
        return replace(
            PlantParams(**geometry), left=m, right=replace(m), encoder=EncoderParams(**encoder)
        )
    except RangeError as e:  # named as the user typed it: --supply, not supply_voltage
        flag = FLAGS.get(e.field)
        raise UsageError(f"{flag} {e.reason}" if flag else str(e)) from None
    except ValueError as e:
        raise UsageError(str(e)) from None


def handler(args: argparse.Namespace) -> int:
    from robotd.protocol import PROTOCOL_VERSION
    from robotd.sim import SimBase

    params = _params(args)
    if args.link is not None and not args.link.strip():
        raise UsageError(f"--link needs a file name such as /tmp/robot-base, got {args.link!r}")
    version = PROTOCOL_VERSION if args.protocol_version is None else args.protocol_version
    if not 0 <= version <= 255:
        raise UsageError(f"--protocol-version must be 0..255, got {version}")
    try:
        sim = SimBase(
            params,
            link_path=args.link,
            seed=args.seed,
            corrupt=args.corrupt,
            drop=args.drop,
            protocol_version=version,
            telemetry_batches=not args.no_batches,
        )
        sim.start()
    except (OSError, ValueError) as e:
        print(f"robotctl sim: cannot start the simulated base: {e}", file=sys.stderr)
        return EXIT_FAILED
    stop = threading.Event()
    # Ctrl-C and SIGTERM both end the run cleanly, whenever they arrive.
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        print(f"simulated base on {sim.pty_path}", flush=True)
        if args.link is not None:
            print(f"symlink {args.link} -> {sim.pty_path}", flush=True)
        m = params.left
        print(
            f"r={params.radius} m b={params.track} m C={params.encoder.counts_per_rev} "
            f"no-load {m.no_load_speed:.1f} rad/s tau={m.time_constant} s deadband={m.deadband}; "
            "Ctrl-C to stop",
            flush=True,
        )
        while not stop.wait(0.5):
            if sim.failure is not None:
                print(f"robotctl sim: the simulated base failed: {sim.failure!r}",
                      file=sys.stderr)
                return EXIT_FAILED
        return EXIT_OK
    finally:
        for sig, handler_ in previous.items():
            signal.signal(sig, handler_)
        sim.close()
