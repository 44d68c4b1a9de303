"""Helper processes of the bench (``python -m bench.worker KIND ...``).

Each prints ``ready`` once it is set up, then, when done, one JSON line with its result.

- ``loop``:  a bare asyncio loop doing ``call_at`` on absolute deadlines (the lateness floor);
- ``idle``:  a daemon-sized idle process: robotd's imports, a Zenoh peer session, an idle
             asyncio loop (the CPU floor);
- ``flood``: cmd_vel publisher at a fixed rate (the 1 kHz flood, or a 10 Hz teleop);
- ``zpub``:  raw Zenoh publisher of stamped payloads of a given size (the pub/sub floor);
- ``sim``:   the simulated base on a pty, in its own process (so the daemon's CPU and GIL
             are its own);
- ``skeleton``: what Python can reach for a daemon's tick with none of its logic (the CPU and
             RSS floor): the daemon's libraries imported (pydantic with a model built), a 10 Hz
             asyncio loop on absolute deadlines, per tick one telemetry-sized ``struct``
             decode, Zenoh puts of odom/wheels-sized JSON (each only while a subscriber
             matches, as the daemon's) and five JSON records handed to a writer thread that
             takes them once a second (or once 16 ticks wait) and writes them into an MCAP
             file (zstd chunks closed every second). With ``--link`` and ``--cmd-key`` it also
             has the daemon's wake-ups: a simulated base's telemetry batch read and a
             MotorCommand written per tick, and a teleop's cmd_vel samples queued on Zenoh's
             threads and parsed by the next tick.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from robotd.launch import import_asyncio_without_tls

import_asyncio_without_tls()  # as the daemon does: the floors carry the libraries it carries
import asyncio  # noqa: E402


def _ready() -> None:
    print("ready", flush=True)


def _done(result: dict[str, Any]) -> None:
    print(json.dumps(result), flush=True)


async def _loop(rate: float, duration: float) -> list[float]:
    loop = asyncio.get_running_loop()
    period = 1.0 / rate
    n = max(1, round(duration * rate))
    lateness: list[float] = []
    done = loop.create_future()
    t0 = loop.time() + period

    def tick(k: int) -> None:
        lateness.append(loop.time() - (t0 + k * period))
        if k + 1 >= n:
            done.set_result(None)
        else:
            loop.call_at(t0 + (k + 1) * period, tick, k + 1)

    loop.call_at(t0, tick, 0)
    await done
    return lateness


def cmd_loop(args: argparse.Namespace) -> None:
    _ready()
    lateness = asyncio.run(_loop(args.rate, args.duration))
    _done({"lateness": lateness})


def cmd_idle(args: argparse.Namespace) -> None:
    import zenoh

    import robotd.service  # noqa: F401  (the daemon's imports: same interpreter footprint)
    from bench.procs import peer_config

    session = zenoh.open(peer_config(args.listen))
    try:

        async def idle() -> None:
            await asyncio.sleep(args.duration)

        _ready()
        asyncio.run(idle())
    finally:
        session.close()
    _done({"ok": True})


def _pace(rate: float, duration: float, send: Any) -> dict[str, Any]:
    period = 1.0 / rate
    t0 = time.monotonic()
    end = t0 + duration
    k = sent = 0
    while True:
        due = t0 + k * period
        if due >= end:
            break
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        send(due - t0)
        sent += 1
        k += 1
    return {"sent": sent, "elapsed": time.monotonic() - t0}


def cmd_flood(args: argparse.Namespace) -> None:
    import zenoh

    from bench.procs import client_config

    session = zenoh.open(client_config(args.connect))
    try:
        pub = session.declare_publisher(args.key)
        _ready()

        def send(t: float) -> None:
            w = args.angular + args.wave * math.sin(2 * math.pi * t / 5.0)
            pub.put(json.dumps({"linear": args.linear, "angular": w}))

        result = _pace(args.rate, args.duration, send)
    finally:
        session.close()
    _done(result)


def cmd_zpub(args: argparse.Namespace) -> None:
    import zenoh

    from bench.procs import peer_config

    session = zenoh.open(peer_config(args.listen))
    try:
        pub = session.declare_publisher(args.key)
        _ready()
        time.sleep(args.settle)
        pad = "x" * max(0, args.size - len(json.dumps({"stamp": 0.0, "pad": ""})) - 3)

        def send(_t: float) -> None:
            pub.put(json.dumps({"stamp": time.time(), "pad": pad}, separators=(",", ":")))

        result = _pace(args.rate, args.duration, send)
    finally:
        session.close()
    _done(result)


def cmd_sim(args: argparse.Namespace) -> None:
    from robotd.sim import SimBase

    sim = SimBase(link_path=args.link, baud=args.baud).start()
    try:
        _ready()
        time.sleep(args.duration)
    finally:
        sim.close()
    _done({"ok": True})


def cmd_skeleton(args: argparse.Namespace) -> None:
    import os
    import struct
    import threading
    from collections import deque

    import pydantic
    import serial
    import zenoh
    from mcap.writer import CompressionType, Writer

    from bench.procs import peer_config
    from robotd.protocol import ConfigureBatch, MotorCommand, encode

    # The daemon's libraries, the same interpreter footprint: "import pydantic" alone loads
    # almost nothing (its names load on first use), one model built loads pydantic-core.
    class Cmd(pydantic.BaseModel):
        linear: float = 0.0

    Cmd.model_validate_json(b'{"linear": 0.1}')
    # The daemon's log hand-over: a tick's records are appended without waking the writer,
    # which takes what is queued once a second (or once 16 ticks wait) and closes a chunk.
    pending: deque[list[tuple[int, str, dict[str, Any]]] | None] = deque()
    ready = threading.Condition()

    def writer(path: Path) -> None:
        with path.open("wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start()
            channels: dict[str, int] = {}
            next_flush = time.monotonic() + 1.0
            stop = False
            while not stop:
                with ready:
                    if len(pending) < 16:
                        ready.wait(max(0.0, next_flush - time.monotonic()))
                    batch = list(pending)
                    pending.clear()
                for tick in batch:
                    if tick is None:
                        stop = True
                        break
                    for t, topic, payload in tick:
                        if topic not in channels:
                            channels[topic] = w.register_channel(topic, "json", 0)
                        w.add_message(channels[topic], log_time=t, publish_time=t,
                                      data=json.dumps(payload, separators=(",", ":")).encode())
                    time.sleep(0)  # the GIL handed over between entries, as the daemon's
                if time.monotonic() >= next_flush:
                    w.flush()
                    f.flush()
                    next_flush += 1.0
            w.finish()

    def hand_over(item: list[tuple[int, str, dict[str, Any]]] | None) -> None:
        with ready:
            pending.append(item)
            if item is None or len(pending) == 16:
                ready.notify()

    # The serial side has the daemon's wake-ups and none of its logic: the device is asked for
    # one batch per period once, then each tick writes one prepared MotorCommand frame (which
    # keeps the batches locked onto the ticks, as the daemon's do) and unpacks the head of the
    # newest frame's bytes with one struct call: the cost of a decode, not its meaning (the
    # bytes are still COBS-encoded). Without --link, a prepared head stands in.
    head = struct.Struct("<BBIiiHBhhB")
    frame = struct.pack("<BBIiiHBhhB", 0x86, 7, 123456, 1000, -1000, 0, 3, 50, -50, 1)
    port = None
    if args.link:
        port = serial.Serial(args.link, baudrate=115200, timeout=0)
        os.set_blocking(port.fd, False)
        os.write(port.fd, encode(ConfigureBatch(round(1000 / args.rate), 25), 1))
    motor = encode(MotorCommand(50, -50), 2)
    received: bytearray = bytearray()
    commands: deque[bytes] = deque()
    session = zenoh.open(peer_config(args.listen))
    thread = threading.Thread(target=writer, args=(args.log_dir / "s.mcap",))
    thread.start()
    try:
        pubs = [session.declare_publisher(f"bench/skeleton/{k}") for k in ("odom", "wheels")]
        # The daemon puts only what someone subscribes to, as Zenoh's listeners tell it.
        watched = [p.matching_status.matching for p in pubs]

        def listener(i: int) -> Any:
            return lambda status: watched.__setitem__(i, status.matching)

        _listeners = [  # held: a listener dropped is undeclared
            p.declare_matching_listener(listener(i)) for i, p in enumerate(pubs)]

        async def run() -> int:
            nonlocal frame
            loop = asyncio.get_running_loop()
            last_cmd: dict[str, Any] = {}

            def on_cmd(sample: zenoh.Sample) -> None:
                # the daemon's hand-over: queued on Zenoh's thread, taken by the next tick
                commands.append(sample.payload.to_bytes())

            if args.cmd_key:
                session.declare_subscriber(args.cmd_key, on_cmd)
            if port is not None:
                loop.add_reader(port.fd, lambda: received.extend(os.read(port.fd, 4096)))
            period, n = 1.0 / args.rate, round(args.duration * args.rate)
            t0 = loop.time() + period
            for k in range(n):
                await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
                while commands:
                    last_cmd.update(json.loads(commands.popleft()))
                if received:
                    end = received.rfind(0, 0, len(received) - 1) + 1
                    newest = bytes(received[end:-1])
                    received.clear()
                    if len(newest) >= head.size:
                        frame = newest
                if port is not None:
                    os.write(port.fd, motor)
                _typ, seq, mcu_us, left, right, *_ = head.unpack_from(frame)
                t = time.time_ns()
                odom = {"stamp": t / 1e9, "tick": k, "x": left * 1e-4, "y": right * 1e-4,
                        "theta": mcu_us * 1e-9, "v": last_cmd.get("linear", 0.0),
                        "w": last_cmd.get("angular", 0.0), "mode": "velocity"}
                wheel = {"counts": left, "target": 1.5, "measured": 1.4, "p": 0.1, "i": 2.0,
                         "d": 0.0, "ff": 30.0, "pwm": 50}
                wheels = {"stamp": t / 1e9, "tick": k, "left": wheel, "right": wheel}
                for pub, is_watched, payload in zip(pubs, watched, (odom, wheels), strict=True):
                    if is_watched:
                        pub.put(json.dumps(payload))
                hand_over([(t, topic, payload) for topic, payload in (
                    ("/control/input", {"tick": k, "seq": seq}),
                    ("/serial/motor", {"left": 50, "right": -50}),
                    ("/odom", odom), ("/wheels", wheels),
                    ("/tf", {"x": odom["x"], "y": odom["y"]}))])
            return n

        _ready()
        ticks = asyncio.run(run())
    finally:
        hand_over(None)
        thread.join()
        session.close()
        if port is not None:
            port.close()
    _done({"ticks": ticks})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.worker")
    sub = parser.add_subparsers(dest="kind", required=True)
    p = sub.add_parser("loop")
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--duration", type=float, required=True)
    p.set_defaults(func=cmd_loop)
    p = sub.add_parser("idle")
    p.add_argument("--listen", required=True)
    p.add_argument("--duration", type=float, required=True)
    p.set_defaults(func=cmd_idle)
    p = sub.add_parser("flood")
    p.add_argument("--connect", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--linear", type=float, default=0.2)
    p.add_argument("--angular", type=float, default=0.0)
    p.add_argument("--wave", type=float, default=0.0, help="amplitude of a 5 s sine on angular")
    p.set_defaults(func=cmd_flood)
    p = sub.add_parser("zpub")
    p.add_argument("--listen", required=True)
    p.add_argument("--key", required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--size", type=int, required=True)
    p.add_argument("--settle", type=float, default=1.0, help="s to wait for the subscriber")
    p.set_defaults(func=cmd_zpub)
    p = sub.add_parser("sim")
    p.add_argument("--link", required=True, help="symlink to create for the pty")
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--baud", type=int, default=115200, help="the line's rate (it paces both ways)")
    p.set_defaults(func=cmd_sim)
    p = sub.add_parser("skeleton")
    p.add_argument("--listen", required=True)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--link", help="a simulated base's pty: its telemetry read, a MotorCommand "
                   "written per tick")
    p.add_argument("--cmd-key", help="a key to subscribe to (the teleop's cmd_vel)")
    p.add_argument("--log-dir", type=Path, required=True,
                   help="where its MCAP file goes (the bench's scratch: a killed worker "
                   "cleans nothing up)")
    p.set_defaults(func=cmd_skeleton)
    args = parser.parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
