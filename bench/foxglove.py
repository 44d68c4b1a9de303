"""What the live Foxglove server costs: CPU per tick with one client subscribed to everything,
and tick lateness while a client stops reading for 10 s.

Three runs of ``robotd`` against the simulated base on a pty (sim in its own process), each with
a 10 Hz teleop on the bus: without ``--foxglove`` (the floor), with it and one client
subscribed to every channel, and with it, one reading client and one that stops reading
(a 4 KiB receive buffer, so its TCP window closes and the server's per-client queue fills).
The clients speak the protocol with plain ``websockets`` in a thread of this process.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from bench.live import Context, _link_up, _status_after, key
from bench.procs import (
    Recorder,
    Worker,
    bus_client,
    cpu_sched_seconds,
    free_port,
    rss_bytes,
)
from bench.report import Figure, at_most

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class _Client:
    """Subscribes to every channel; ``stall_from``..``stall_until`` (monotonic) it reads
    nothing."""

    port: int
    small_buffer: bool = False
    stall_from: float = float("inf")
    stall_until: float = 0.0
    frames: int = 0
    bytes: int = 0
    ready: threading.Event = field(default_factory=threading.Event)
    stop: threading.Event = field(default_factory=threading.Event)
    error: str | None = None

    def start(self) -> threading.Thread:
        thread = threading.Thread(target=self._run, daemon=True)
        thread.start()
        return thread

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as exc:  # reported with the figure, the run goes on
            self.error = f"{type(exc).__name__}: {exc}"
            self.ready.set()

    async def _main(self) -> None:
        import websockets

        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if self.small_buffer:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", self.port))
        async with websockets.connect(f"ws://127.0.0.1:{self.port}", sock=sock,
                                      subprotocols=[SUBPROTOCOL], max_size=2**24,
                                      max_queue=4) as ws:
            while True:
                msg = json.loads(await ws.recv())
                if msg["op"] == "advertise":
                    break
            subs = [{"id": i, "channelId": ch["id"]} for i, ch in enumerate(msg["channels"])]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            self.ready.set()
            while not self.stop.is_set():
                now = time.monotonic()
                if self.stall_from <= now < self.stall_until:
                    await asyncio.sleep(0.05)
                    continue
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                self.frames += 1
                self.bytes += len(frame)


@dataclass
class _Run:
    """One daemon of a round: its sim, teleop, status recorder and Foxglove clients."""

    name: str
    foxglove: bool
    stalled_client: bool = False
    port: int = field(default_factory=free_port)
    clients: list[_Client] = field(default_factory=list)
    status: Recorder = field(default_factory=Recorder)

    def start(self, ctx: Context, stack: contextlib.ExitStack, lifetime: float) -> None:
        extra = ["--foxglove", f"127.0.0.1:{self.port}"] if self.foxglove else []
        d, sim = ctx.sim_daemon(self.name, lifetime + 60, extra=extra)
        self.daemon = d

        def stop() -> None:
            for c in self.clients:
                c.stop.set()
            d.stop()
            sim.kill()
            ctx.logs += d.logs()

        stack.callback(stop)
        ctx.ready_times.append(d.start())
        session = stack.enter_context(bus_client(d.endpoint))
        session.declare_subscriber(key("status"), self.status)
        teleop = Worker("flood", "--connect", d.endpoint, "--key", key("cmd_vel"),
                        "--rate", "10", "--duration", str(lifetime + 10),
                        "--linear", "0.2", "--wave", "0.8")
        stack.callback(teleop.kill)
        teleop.wait_ready()
        if self.foxglove:
            self.clients.append(_Client(self.port))
        if self.stalled_client:
            self.clients.append(_Client(self.port, small_buffer=True))
        for c in self.clients:
            c.start()
            if not c.ready.wait(10) or c.error:
                raise RuntimeError(f"foxglove client: {c.error or 'not ready'}")


def _round(ctx: Context, runs: list[_Run], duration: float,
           stall: float | None = None) -> dict[str, dict[str, Any]]:
    """Start every run, then measure them all over the same window (same machine load)."""
    out: dict[str, dict[str, Any]] = {}
    with contextlib.ExitStack() as stack:
        for run in runs:
            run.start(ctx, stack, duration + 10)
        time.sleep(2.0)
        now = time.monotonic()
        begin = [(_status_after(r.status, now), cpu_sched_seconds(r.daemon.pid),
                  (r.clients[0].frames, r.clients[0].bytes) if r.clients else (0, 0))
                 for r in runs]
        for r in runs:
            if r.stalled_client and stall is not None:
                r.clients[1].stall_from = time.monotonic()
                r.clients[1].stall_until = time.monotonic() + stall
        time.sleep(duration)
        now = time.monotonic()
        for r, ((m0, s0), c0, f0) in zip(runs, begin, strict=True):
            m1, s1 = _status_after(r.status, now)
            c1 = cpu_sched_seconds(r.daemon.pid)
            _link_up(s0, s1)
            ticks = s1["loop"]["ticks"] - s0["loop"]["ticks"]
            out[r.name] = {
                "cpu_per_tick_us": (c1 - c0) / ticks * 1e6, "ticks": ticks, "wall": m1 - m0,
                "lateness": s1["loop"]["lateness"],
                "missed": s1["loop"]["missed"] - s0["loop"]["missed"],
                "frames": (r.clients[0].frames - f0[0]) if r.clients else 0,
                "kB_s": ((r.clients[0].bytes - f0[1]) / (m1 - m0) / 1e3) if r.clients else 0,
                "rss_mb": rss_bytes(r.daemon.pid) / 2**20,
            }
        for r in runs:
            if r.stalled_client:  # what reached the stalled client, against the reader
                time.sleep(3.0)
                out[r.name]["stalled_after"] = (f"{r.clients[1].frames} of "
                                                f"{r.clients[0].frames} frames")
    return out


def figures(ctx: Context) -> list[Figure]:
    duration = 60.0 if ctx.long else 15.0
    cost = _round(ctx, [_Run("foxglove-off", False), _Run("foxglove-on", True)], duration)
    base, live = cost["foxglove-off"], cost["foxglove-on"]
    lat_round = _round(ctx, [_Run("foxglove-reader", True),
                             _Run("foxglove-stall", True, stalled_client=True)],
                       max(duration, 12.0), stall=10.0)
    stall, reader = lat_round["foxglove-stall"], lat_round["foxglove-reader"]
    extra = live["cpu_per_tick_us"] - base["cpu_per_tick_us"]
    lat, lat0 = stall["lateness"], reader["lateness"]
    return [
        Figure("foxglove_cpu_per_tick", extra, "us", "<= 1000 us", base["cpu_per_tick_us"],
               at_most(1000.0),
               f"extra daemon CPU per tick with one client subscribed to every channel "
               f"({live['frames'] / live['wall']:.0f} frames/s, {live['kB_s']:.1f} kB/s "
               f"received); floor = the whole CPU per tick of a daemon without --foxglove run "
               f"at the same time; "
               f"{live['ticks']} ticks; RSS {live['rss_mb']:.1f} MB vs {base['rss_mb']:.1f} MB"),
        Figure("foxglove_stall_lateness_p99", lat["p99_ms"], "ms", "<= floor + 1 ms",
               lat0["p99_ms"], lambda v, f: f is not None and v <= f + 1.0,
               f"one client reads nothing for 10 s (4 KiB receive buffer) while another reads; "
               f"floor = p99 of a daemon with one reading client run at the same time; max "
               f"{lat['max_ms']:.3g} ms (floor {lat0['max_ms']:.3g}); missed ticks "
               f"{stall['missed']} (floor {reader['missed']}); the stalled client received "
               f"{stall['stalled_after']} the reader did"),
    ]
