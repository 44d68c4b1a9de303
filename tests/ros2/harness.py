"""Processes of the emulated ROS 2 side (router and node, in the side venv) for the tests."""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path
from typing import Any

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
