"""A command port and a context that record what the console asks, and a tiny fake robot.

They stand in for the daemon where a test is about the socket and the page themselves (wire
format, token, flood, page behaviour); the tests against a real ``robotd --sim`` process use
neither.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any

from robotd.config import Settings, as_plain
from robotd.frontends import FrontEndContext
from robotd.inbox import EstopState, Verdict
from tests.conftest import pick_free_port


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    """Poll ``pred`` until truthy (returns it), or fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not (got := pred()):
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(0.02)
    return got


@dataclass
class FakePort:
    """CommandPort's surface: calls recorded, the latch kept, cmd_vel refused while latched."""

    settings: Settings
    calls: list[tuple[Any, ...]] = field(default_factory=list)
    release_presses: list[int | None] = field(default_factory=list)
    estop_state: EstopState = field(default_factory=EstopState)
    cmd: tuple[float, float] = (0.0, 0.0)
    motion_count: int = 0

    def cmd_vel(self, source: str, linear: float, angular: float) -> Verdict:
        self.calls.append(("cmd_vel", source, linear, angular))
        if self.estop_state.latched:
            return Verdict(False, "e-stop latched")
        self.cmd = (linear, angular)
        self.motion_count += 1
        return Verdict(True)

    def goal(self, source: str, x: float, y: float, theta: float | None) -> Verdict:
        self.calls.append(("goal", source, x, y, theta))
        if self.estop_state.latched:
            return Verdict(False, "e-stop latched")
        self.motion_count += 1
        return Verdict(True)

    def stop(self, source: str) -> None:
        self.calls.append(("stop", source))
        self.cmd = (0.0, 0.0)

    def estop(self, source: str, reason: str | None = None) -> None:
        self.calls.append(("estop", source, reason))
        self.estop_state = EstopState(True, 0.0, source, reason, self.estop_state.presses + 1)
        self.cmd = (0.0, 0.0)

    def release(self, source: str, reason: str | None = None,
                presses: int | None = None) -> None:
        self.calls.append(("release", source, reason))
        self.release_presses.append(presses)
        self.estop_state = EstopState(presses=self.estop_state.presses)

    def reject(self, source: str, key: str, reason: str) -> None:
        self.calls.append(("reject", source, key, reason))

    def live_config(self) -> dict[str, Any]:
        return {"revision": 0, "config": as_plain(self.settings)}

    def live_params(self) -> Any:
        return self.settings.controller

    def kinds(self) -> list[str]:
        return [c[0] for c in self.calls]

    def motion(self) -> list[tuple[Any, ...]]:
        """What would have reached the motors (cmd_vel and goal calls)."""
        return [c for c in self.calls if c[0] in ("cmd_vel", "goal")]


@dataclass
class FakeSnapshot:
    stamp_ns: int
    tick: int
    odom: dict[str, Any]
    wheels: dict[str, Any]
    estop: EstopState


class FakeRobot:
    """Integrates the last accepted cmd_vel into a pose, one snapshot per 0.1 s."""

    def __init__(self, port: FakePort) -> None:
        self.port = port
        self.x = self.y = self.theta = 0.0
        self.tick = 0

    def step(self, dt: float = 0.1) -> FakeSnapshot:
        v, w = self.port.cmd
        self.theta += w * dt
        self.x += v * math.cos(self.theta) * dt
        self.y += v * math.sin(self.theta) * dt
        self.tick += 1
        wheel = {"target": v / 0.033, "measured": v / 0.033 * 0.9}
        odom = {"stamp": self.tick * dt, "tick": self.tick, "x": self.x, "y": self.y,
                "theta": self.theta, "v": v, "w": w,
                "mode": "velocity" if v or w else "idle", "goal": None}
        return FakeSnapshot(self.tick, self.tick, odom, {"left": wheel, "right": wheel},
                            self.port.estop_state)


@dataclass
class Served:
    port: FakePort
    robot: FakeRobot
    http_port: int
    loop: asyncio.AbstractEventLoop
    outputs: list[Any]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}/"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.http_port}/ws"

    def call(self, fn: Any, *args: Any) -> Any:
        """Run ``fn(*args)`` on the server's loop and return its result."""
        return asyncio.run_coroutine_threadsafe(_call(fn, *args), self.loop).result(5)


async def _call(fn: Any, *args: Any) -> Any:
    return fn(*args)


def make_settings(token: str | None = "test-token-0123456789", **web: Any) -> Settings:
    data: dict[str, Any] = {"enabled": True, "listen": "127.0.0.1:8080", **web}
    if token is not None:
        data["token"] = token
    return Settings.model_validate({"web": data})


@contextmanager
def serve_console(settings: Settings, *, tick: bool = True) -> Iterator[Served]:
    """The console's ``run`` on its own loop in a thread, fed by a FakeRobot every 0.1 s."""
    from robotd.web import server

    http_port = pick_free_port()
    settings = settings.model_copy(update={"web": settings.web.model_copy(
        update={"listen": f"127.0.0.1:{http_port}"})})
    port = FakePort(settings)
    robot = FakeRobot(port)
    loop = asyncio.new_event_loop()
    outputs: list[Any] = []
    ready = threading.Event()
    ctx = FrontEndContext(settings=settings, commands=port,  # type: ignore[arg-type]
                          add_output=lambda a: (outputs.append(a), ready.set()),
                          remove_output=outputs.remove, status=lambda: {}, loop=loop,
                          log=logging.getLogger("test.web"))

    async def main() -> None:
        async def ticks() -> None:
            while tick:
                await asyncio.sleep(0.1)
                snap = robot.step()
                for out in list(outputs):
                    out.on_tick(snap)

        task = asyncio.create_task(ticks())
        try:
            await server.run(ctx)
        finally:
            task.cancel()

    runner = threading.Thread(target=lambda: loop.run_until_complete(_guard(main())),
                              daemon=True)
    runner.start()
    assert ready.wait(10), "console did not start"
    try:
        yield Served(port, robot, http_port, loop, outputs)
    finally:
        for t in asyncio.all_tasks(loop):
            loop.call_soon_threadsafe(t.cancel)
        runner.join(10)
        loop.close()


async def _guard(coro: Any) -> None:
    with suppress(asyncio.CancelledError):
        await coro
