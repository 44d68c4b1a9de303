"""Processes of the emulated ROS 2 side (router and node, in the side venv), and the bridge
in this process with a recording command port, for the tests and the bench."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from robotd.config import Settings
from robotd.link_sections import Ros2Settings
from robotd.ros2 import bridge as bridge_mod

HERE = Path(__file__).parent / "rosside"
START_TIMEOUT = 20.0  # s; the machine is shared


class SideProcess:
    """A side script whose stdout is JSON lines; the first one says it is ready."""

    def __init__(self, python: Path, script: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [str(python), str(HERE / script), *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, bufsize=1,
        )
        self._lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()
        self.ready = self.next_line(START_TIMEOUT)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self._lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def next_line(self, timeout: float) -> dict[str, Any]:
        with self._cond:
            ok = self._cond.wait_for(lambda: self._lines or self.proc.poll() is not None,
                                     timeout)
            if not self._lines:
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""
                raise AssertionError(f"no answer from {self.proc.args} (ok={ok}): {err}")
            return json.loads(self._lines.pop(0))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()


class Router(SideProcess):
    def __init__(self, python: Path, port: int) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        super().__init__(python, "router.py", "--listen", self.endpoint)


class RosNode(SideProcess):
    def __init__(self, python: Path, router: str, domain: int = 0) -> None:
        super().__init__(python, "node.py", "--router", router, "--domain", str(domain))

    def request(self, op: str, timeout: float = 20.0, **kw: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"op": op, **kw}) + "\n")
        self.proc.stdin.flush()
        answer = self.next_line(timeout)
        assert answer.pop("ok"), answer
        return answer

    def publishers(self, topic: str) -> list[dict[str, Any]]:
        return [p for p in self.request("graph")["publishers"] if p["topic"] == topic]

    def subscriptions(self, topic: str) -> list[dict[str, Any]]:
        return [p for p in self.request("graph")["subscriptions"] if p["topic"] == topic]

    def stats(self, topic: str) -> dict[str, Any]:
        return self.request("stats").get(topic, {})


@dataclass
class Verdict:
    accepted: bool
    reason: str | None = None


@dataclass
class RecordingPort:
    calls: list[tuple[Any, ...]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def cmd_vel(self, source: str, linear: float, angular: float,
                at: float | None = None) -> Verdict:
        with self.lock:
            self.calls.append(("cmd_vel", source, linear, angular))
        return Verdict(True)

    def goal(self, source: str, x: float, y: float, theta: float | None,
             at: float | None = None) -> Verdict:
        with self.lock:
            self.calls.append(("goal", source, x, y, theta))
        return Verdict(True)

    def reject(self, source: str, key: str, reason: str) -> None:
        with self.lock:
            self.calls.append(("reject", source, key, reason))

    def of(self, kind: str) -> list[tuple[Any, ...]]:
        with self.lock:
            return [c for c in self.calls if c[0] == kind]


class InProcessBridge:
    """bridge.run(ctx) on an asyncio loop in a thread, ticking a fake snapshot at 20 Hz."""

    def __init__(self, router: str, **ros: Any) -> None:
        self.settings = Settings(ros2=Ros2Settings(enabled=True, router=router, **ros))
        self.port = RecordingPort()
        self.loop = asyncio.new_event_loop()
        self.outputs: list[Any] = []
        self.pose = [0.0, 0.0, 0.0]
        self.ticks = 0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        ctx = SimpleNamespace(
            settings=self.settings, commands=self.port, loop=self.loop,
            log=logging.getLogger("test.ros2"), add_output=self.outputs.append,
            remove_output=self.outputs.remove, status=dict,
        )
        self._task = asyncio.run_coroutine_threadsafe(self._main(ctx), self.loop)

    async def _main(self, ctx: Any) -> None:
        try:
            await self._run(ctx)
        finally:
            self._done.set()

    async def _run(self, ctx: Any) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(bridge_mod.run(ctx))
            while True:
                await asyncio.sleep(0.05)
                self.ticks += 1
                self.pose = [0.01 * self.ticks, -0.002 * self.ticks, math.sin(0.1 * self.ticks)]
                snap = SimpleNamespace(
                    stamp_ns=time.time_ns(), tick=self.ticks,
                    odom={"x": self.pose[0], "y": self.pose[1], "theta": self.pose[2],
                          "v": 0.2, "w": 0.1 * self.ticks},
                    wheels={"left": {"counts": self.ticks, "measured": 1.5},
                            "right": {"counts": -self.ticks, "measured": -1.5}},
                )
                for out in list(self.outputs):
                    out.on_tick(snap)
                    if self.ticks % 10 == 0:
                        out.on_status({"stamp": time.time(), "mode": "idle",
                                       "link": {"state": "up"}})

    def close(self) -> None:
        self._task.cancel()
        assert self._done.wait(10), "the bridge did not stop"
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()
