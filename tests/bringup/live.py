"""A real ``robotd --sim`` with a TOML config, and robotctl against it (subprocesses, Zenoh on
a free loopback port)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from tests.conftest import pick_free_port

NAME = "bringup"


def robotctl(endpoint: str, *argv: str, timeout: float = 60.0,
             stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robotctl", "--name", NAME, "--connect", endpoint, *argv],
        capture_output=True, text=True, timeout=timeout,
        input=stdin, stdin=None if stdin is not None else subprocess.DEVNULL,
    )


@contextmanager
def robotd(tmp_path: Path, config: str) -> Iterator[str]:
    """robotd --sim with ``config`` as its TOML file; yields the endpoint once the link is up."""
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    conf = tmp_path / f"robotd-{time.monotonic_ns()}.toml"
    conf.write_text(config)
    err_path = conf.with_suffix(".stderr")
    with err_path.open("w") as err:  # a file, not a pipe nobody reads
        proc = subprocess.Popen(
            [sys.executable, "-m", "robotd", "--sim", "--name", NAME, "--listen", endpoint,
             "--log-dir", str(tmp_path / "logs"), "--config", str(conf)],
            stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            deadline = time.monotonic() + 20
            while True:
                st = robotctl(endpoint, "status", "--json", timeout=10)
                if st.returncode == 0 and json.loads(st.stdout)["status"]["link"]["state"] == "up":
                    break
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(
                        f"robotd --sim did not come up: {st.stderr}\n{err_path.read_text()}"
                    )
                time.sleep(0.3)
            yield endpoint
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextmanager
def session(endpoint: str) -> Iterator[zenoh.Session]:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    try:
        yield s
    finally:
        s.close()
