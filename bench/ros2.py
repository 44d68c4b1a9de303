"""ROS 2 bridge figures: the cost of rendering one tick, and the return after a router restart.

The ROS side is the emulated one of tests/ros2 (router as rmw_zenohd and a node, on
eclipse-zenoh 1.6.2 in the side venv); the bridge runs in this process with a recording
command port.

- ``ros2_on_tick_p50``: the bridge's on_tick (Odometry, TFMessage and JointState built,
  CDR-encoded and put with attachments); floor: the same three puts of ready payloads.
- ``ros2_resume_after_router``: from a restarted router's "ready" to the node's next /odom;
  floor: a fresh client session opening against that router.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import time
from types import SimpleNamespace
from typing import Any

import zenoh

from bench.report import Figure, below
from tests.conftest import pick_free_port
from tests.daemon.helpers import client_config
from tests.daemon_harness import wait_for
from tests.ros2 import side_env
from tests.ros2.harness import InProcessBridge, RosNode, Router

TIMEOUT = 30.0


def _on_tick_times(bridge: InProcessBridge, n: int) -> tuple[list[float], list[float]]:
    """Per-call seconds of on_tick, and of the bare puts, both timed on the bridge's loop."""
    adapter = bridge.outputs[0]
    snap = SimpleNamespace(
        stamp_ns=time.time_ns(), tick=1,
        odom={"x": 1.0, "y": 2.0, "theta": 0.3, "v": 0.1, "w": 0.2},
        wheels={"left": {"counts": 10, "measured": 1.0}, "right": {"counts": 12, "measured": 1.1}},
    )
    payloads = [(adapter._publishers[r], b"\0" * size) for r, size in
                (("odom", 724), ("tf", 100), ("joint_states", 120))]
    attachment = b"\0" * 33

    async def run() -> tuple[list[float], list[float]]:
        ticks, puts = [], []
        for _ in range(n):
            t = time.perf_counter()
            adapter.on_tick(snap)
            ticks.append(time.perf_counter() - t)
            t = time.perf_counter()
            for publisher, payload in payloads:
                publisher.put(payload, attachment=attachment)
            puts.append(time.perf_counter() - t)
            await asyncio.sleep(0.002)
        return ticks, puts

    return asyncio.run_coroutine_threadsafe(run(), bridge.loop).result(TIMEOUT * 4)


def figures(ctx: Any) -> list[Figure]:
    python = side_env.ensure()
    port = pick_free_port()
    router = Router(python, port)
    node = RosNode(python, router.endpoint)
    bridge = InProcessBridge(router.endpoint)
    resumes: list[float] = []
    opens: list[float] = []
    try:
        wait_for(lambda: node.stats("/odom").get("count", 0) > 5, TIMEOUT)
        ticks, puts = _on_tick_times(bridge, 2000 if ctx.long else 500)
        for _ in range(5 if ctx.long else 3):
            router.kill()
            wait_for(lambda: not node.publishers("/odom"), TIMEOUT)
            router = Router(python, port)
            t0 = time.monotonic()
            before = node.stats("/odom")["count"]
            wait_for(lambda b=before: node.stats("/odom")["count"] > b, TIMEOUT, step=0.01)
            resumes.append(time.monotonic() - t0)
            t0 = time.monotonic()
            zenoh.open(client_config(router.endpoint)).close()
            opens.append(time.monotonic() - t0)
    finally:
        bridge.close()
        node.kill()
        router.kill()
    us = 1e6
    return [
        Figure("ros2_on_tick_p50", statistics.median(ticks) * us, "us", "< 1000 us (1 % of T)",
               statistics.median(puts) * us, below(1000.0),
               f"median of {len(ticks)} on the loop; floor: the three bare puts"),
        Figure("ros2_resume_after_router", statistics.median(resumes), "s", "< 5 s",
               statistics.median(opens), below(5.0),
               f"router restarted {len(resumes)} times: "
               + ", ".join(f"{x:.2f}" for x in resumes)
               + "; floor: a new client session opening"),
    ]


if __name__ == "__main__":
    print(json.dumps([f.to_dict() for f in figures(SimpleNamespace(long=False))], indent=1))
