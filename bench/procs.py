"""Processes under measurement: robotd as a subprocess, workers, /proc readings, the bus client.

Loopback only: every Zenoh endpoint is ``tcp/127.0.0.1:<free port>``, multicast scouting off.
The bench never forks after opening a Zenoh session: children are started with ``subprocess``
(fork+exec in C, no Python code runs in the child before exec).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
BIN = Path(PYTHON).parent
CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def tool(name: str) -> str:
    """A console script of the venv (robotd, robotctl), or the bare name on PATH."""
    path = BIN / name
    return str(path) if path.exists() else name


# --- /proc ----------------------------------------------------------------------------------


def cpu_stat_seconds(pid: int) -> float:
    """utime + stime of the whole process (all threads), seconds; CLK_TCK resolution."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def cpu_sched_seconds(pid: int) -> float:
    """CPU time of every live thread from schedstat (ns resolution), seconds."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError):
            total += int((task / "schedstat").read_text().split()[0])
    return total / 1e9


def cpu_main_thread_seconds(pid: int) -> float:
    """CPU time of the main thread alone (the asyncio loop), seconds."""
    return int(Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[0]) / 1e9


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


# --- systemd notify socket -------------------------------------------------------------------


class NotifySocket:
    """A datagram socket standing in for systemd: robotd sends READY=1 to it."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / "notify.sock"
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.path))
        self.messages: list[tuple[float, str]] = []

    def wait_for(self, key: str, deadline: float, alive: Callable[[], bool]) -> float | None:
        """monotonic time when a datagram containing ``key`` (e.g. READY=1) arrived."""
        while time.monotonic() < deadline and alive():
            self.sock.settimeout(max(0.01, min(0.2, deadline - time.monotonic())))
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            now = time.monotonic()
            text = data.decode(errors="replace")
            self.messages.append((now, text))
            if key in text.splitlines():
                return now
        return None

    def close(self) -> None:
        self.sock.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


# --- robotd ------------------------------------------------------------------------------------


@dataclass
class Daemon:
    """``robotd`` as a subprocess on a free loopback port, READY timed over NOTIFY_SOCKET."""

    workdir: Path
    period: float | None = None
    serial_port: str | None = None  # None: --sim
    name: str = "bench"
    log: bool = True
    extra: Sequence[str] = ()
    port: int = field(default_factory=free_port)
    command: Sequence[str] = ()  # what runs in place of the robotd script (bench.ablation)

    def __post_init__(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.log_dir = self.workdir / "logs"
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready_s: float | None = None
        self.stderr_path = self.workdir / "robotd.stderr"

    @property
    def endpoint(self) -> str:
        return endpoint(self.port)

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def argv(self) -> list[str]:
        args = [*(self.command or [tool("robotd")]), "--name", self.name,
                "--listen", self.endpoint, "--log-dir", str(self.log_dir)]
        args += ["--sim"] if self.serial_port is None else ["--port", self.serial_port]
        if self.period is not None:
            args += ["--period", repr(self.period)]
        if not self.log:
            config = self.workdir / "nolog.toml"
            config.write_text("[log]\nenabled = false\n")
            args += ["--config", str(config)]
        return [*args, *self.extra]

    def start(self, timeout: float = 20.0) -> float:
        """Start and wait for READY=1; returns seconds from spawn to READY."""
        notify = NotifySocket(self.workdir)
        env = {**os.environ, "NOTIFY_SOCKET": str(notify.path)}
        env.pop("WATCHDOG_USEC", None)
        try:
            t0 = time.monotonic()
            self.proc = subprocess.Popen(
                self.argv(), env=env, cwd=self.workdir, stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=self.stderr_path.open("wb"),
            )
            got = notify.wait_for("READY=1", t0 + timeout, lambda: self.proc.poll() is None)  # type: ignore[union-attr]
        finally:
            notify.close()
        if got is None:
            self.stop()
            tail = self.stderr_path.read_text(errors="replace")[-1500:]
            raise RuntimeError(f"robotd did not become READY within {timeout} s:\n{tail}")
        self.ready_s = got - t0
        return self.ready_s

    def stop(self, timeout: float = 10.0) -> int | None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return None if proc is None else proc.returncode
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait(5)

    def logs(self) -> list[Path]:
        return sorted(self.log_dir.glob("*.mcap"))

    def __enter__(self) -> Daemon:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# --- workers (python -m bench.worker ...) ----------------------------------------------------


class Worker:
    """A helper process; its first stdout line is ``ready``, its last a JSON result."""

    live: ClassVar[list[Worker]] = []
    """Every worker started and not yet reaped: :func:`kill_workers` ends them."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [PYTHON, "-m", "bench.worker", *args], cwd=ROOT, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        Worker.live.append(self)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout: float = 20.0) -> None:
        assert self.proc.stdout is not None
        result: list[str] = []
        reader = threading.Thread(target=lambda: result.append(self.proc.stdout.readline()),  # type: ignore[union-attr]
                                  daemon=True)
        reader.start()
        reader.join(timeout)
        if not result or result[0].strip() != "ready":
            self.proc.kill()
            err = self.proc.stderr.read() if self.proc.stderr else ""  # type: ignore[union-attr]
            raise RuntimeError(f"worker {self.proc.args} not ready: {result!r} {err[-1500:]}")

    def result(self, timeout: float = 120.0) -> dict[str, Any]:
        try:
            out, err = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is not None:
                with contextlib.suppress(ValueError):
                    Worker.live.remove(self)
        lines = [ln for ln in out.splitlines() if ln.strip()]
        if self.proc.returncode != 0 or not lines:
            raise RuntimeError(f"worker {self.proc.args} failed ({self.proc.returncode}): "
                               f"{err[-1500:]}")
        return dict(json.loads(lines[-1]))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        with contextlib.suppress(ValueError):
            Worker.live.remove(self)

    def __enter__(self) -> Worker:
        """``with Worker(...) as w``: ready on entering, killed on leaving."""
        self.wait_ready()
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()


def kill_workers() -> None:
    """End the workers a failed group left behind (each by its own pid)."""
    for worker in list(Worker.live):
        worker.kill()


# --- bus client --------------------------------------------------------------------------------


def client_config(connect: str) -> Any:
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([connect]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def peer_config(listen: str) -> Any:
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps([listen]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


class Recorder:
    """Samples of one key: (time.time() on arrival, monotonic on arrival, payload bytes).

    The callback runs on a Zenoh thread and only stamps and appends (list.append is atomic).
    """

    def __init__(self) -> None:
        self.samples: list[tuple[float, float, bytes]] = []

    def __call__(self, sample: Any) -> None:
        self.samples.append((time.time(), time.monotonic(), sample.payload.to_bytes()))

    def json(self) -> list[tuple[float, float, dict[str, Any]]]:
        return [(w, m, json.loads(p)) for w, m, p in self.samples]

    def latest(self) -> dict[str, Any] | None:
        return json.loads(self.samples[-1][2]) if self.samples else None


@contextlib.contextmanager
def bus_client(connect: str) -> Iterator[Any]:
    import zenoh

    session = zenoh.open(client_config(connect))
    try:
        yield session
    finally:
        session.close()


def wait_until(cond: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()
