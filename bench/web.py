"""The web console's cost: memory, and late control ticks with pages open or flooding.

One ``robotd --sim --web`` runs two phases: 8 pages each streaming cmd_vel at 10 Hz and
receiving every tick, then one page flooding (reconnecting each time it is closed). Each phase
counts the daemon's late ticks (``status.loop.late``: > 20 % of a period behind) next to a bare
10 Hz asyncio loop run at the same time on the same machine (the floor). RSS is compared with a
daemon started without ``--web`` in the same run.
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

from bench.live import Context
from bench.procs import Worker, free_port, rss_bytes
from bench.report import Figure

PAGES = 8
LATE = 0.02  # s: the daemon's own "late" threshold at 10 Hz (20 % of the period)


def _fewer_than_floor_plus(slack: int) -> Any:
    return lambda v, f: f is not None and v <= f + slack


async def _status(url: str) -> dict[str, Any]:
    from websockets.asyncio.client import connect

    async with connect(url) as ws:
        await ws.send(json.dumps({"type": "hello", "token": None}))
        while True:
            msg = json.loads(await ws.recv())
            if msg["type"] == "status":
                return msg["status"]


async def _page(url: str, stop: asyncio.Event) -> int:
    from websockets.asyncio.client import connect

    ticks = 0
    async with connect(url) as ws:
        await ws.send(json.dumps({"type": "hello", "token": None}))

        async def read() -> None:
            nonlocal ticks
            async for raw in ws:
                ticks += json.loads(raw)["type"] == "tick"

        reader = asyncio.create_task(read())
        while not stop.is_set():
            await ws.send(json.dumps({"type": "cmd_vel", "linear": 0.05, "angular": 0.0}))
            await asyncio.sleep(0.1)
        reader.cancel()
    return ticks


async def _flood(url: str, stop: asyncio.Event) -> tuple[int, int]:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    sent = closes = 0
    while not stop.is_set():
        try:
            async with connect(url) as ws:
                await ws.send(json.dumps({"type": "hello", "token": None}))
                while not stop.is_set():
                    await ws.send('{"type": "stop"}')
                    sent += 1
                    if sent % 64 == 0:
                        await asyncio.sleep(0)  # let the close arrive
        except ConnectionClosed:
            closes += 1
    return sent, closes


async def _phase(url: str, duration: float, flood: bool) -> tuple[dict[str, Any], ...]:
    before = await _status(url)
    stop = asyncio.Event()
    tasks = ([asyncio.create_task(_flood(url, stop))] if flood
             else [asyncio.create_task(_page(url, stop)) for _ in range(PAGES)])
    await asyncio.sleep(duration)
    stop.set()
    results = await asyncio.gather(*tasks)
    after = await _status(url)
    return before, after, {"results": results}


def _floor_late(worker: Worker, timeout: float) -> int:
    return sum(1 for late in worker.result(timeout)["lateness"] if late > LATE)


def figures(ctx: Context) -> list[Figure]:
    duration = 60.0 if ctx.long else 15.0
    port = free_port()
    url = f"ws://127.0.0.1:{port}/ws"
    on = ctx.daemon("web", extra=("--web", f"127.0.0.1:{port}"))
    off = ctx.daemon("web-off")
    try:
        ctx.ready_times.append(on.start())
        off.start()
        time.sleep(3.0)  # both ticking, imports done
        rss_on, rss_off = rss_bytes(on.pid), rss_bytes(off.pid)
        off.stop()
        floor = Worker("loop", "--rate", "10", "--duration", str(duration))
        floor.wait_ready()
        b1, a1, pages = asyncio.run(_phase(url, duration, flood=False))
        floor_pages = _floor_late(floor, duration + 30)
        floor = Worker("loop", "--rate", "10", "--duration", str(duration))
        floor.wait_ready()
        b2, a2, flood = asyncio.run(_phase(url, duration, flood=True))
        floor_flood = _floor_late(floor, duration + 30)
    finally:
        on.stop()
        off.stop()
        ctx.logs += on.logs()
    ticks = pages["results"]
    sent, closes = flood["results"][0]
    return [
        Figure("web_rss_cost", (rss_on - rss_off) / 2**20, "MiB", "(context) robotd --sim --web "
               "minus robotd --sim, same run", None, None,
               f"{rss_on / 2**20:.1f} vs {rss_off / 2**20:.1f} MiB"),
        Figure("web_late_ticks_pages", a1["loop"]["late"] - b1["loop"]["late"], "ticks",
               f"<= floor + 2 over {duration:.0f} s", floor_pages, _fewer_than_floor_plus(2),
               f"{PAGES} pages at 10 Hz, each got {min(ticks)}-{max(ticks)} ticks; missed "
               f"{a1['loop']['missed'] - b1['loop']['missed']}"),
        Figure("web_late_ticks_flood", a2["loop"]["late"] - b2["loop"]["late"], "ticks",
               f"<= floor + 2 over {duration:.0f} s", floor_flood, _fewer_than_floor_plus(2),
               f"one page sent {sent} messages ({sent / duration:.0f}/s), closed {closes} "
               f"times; missed {a2['loop']['missed'] - b2['loop']['missed']}"),
    ]
