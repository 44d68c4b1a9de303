"""Hardware-in-the-loop fixtures (helpers in hil_support.py)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from hil_support import (
    FIRMWARE,
    HARNESS,
    ROBOT_BASE_ELF,
    Client,
    Harness,
    toolchain_problem,
)

from tests.conftest import unavailable


def _make(directory: Path) -> None:
    done = subprocess.run(
        ["make", "-s", "-C", str(directory)], capture_output=True, text=True, timeout=600
    )
    if done.returncode != 0:
        pytest.fail(f"make -C {directory} failed:\n{done.stdout}\n{done.stderr}")


@pytest.fixture(scope="session")
def built() -> None:
    """Build the harness and the firmware (incremental), or skip/fail per the CI rule."""
    problem = toolchain_problem()
    if problem:
        unavailable(f"HIL toolchain missing: {problem}", "apt install simavr libsimavr-dev "
                    "gcc-avr avr-libc arduino-core-avr pkg-config")
    _make(FIRMWARE / "hil")
    _make(FIRMWARE)
    assert HARNESS.exists() and ROBOT_BASE_ELF.exists()


HANG_RIGHT_PWM = 77
"""A MotorCommand with this right PWM hangs the hang variant of robot_base (a hung sketch)."""


@pytest.fixture(scope="session")
def hang_elf(built: None) -> Path:
    """robot_base built with RB_TEST_HANG_RIGHT_PWM: the hardware watchdog's test."""
    done = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE), "BUILD=build/hang",
         f"EXTRA_DEFS=-DRB_TEST_HANG_RIGHT_PWM={HANG_RIGHT_PWM}"],
        capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        pytest.fail(f"the hang variant did not build:\n{done.stdout}\n{done.stderr}")
    return FIRMWARE / "build" / "hang" / "robot_base.elf"


@pytest.fixture
def start_harness(built: None, tmp_path: Path) -> Iterator[object]:
    """``start_harness(*extra_args, speed=0)`` -> Harness; all are stopped at teardown."""
    started: list[Harness] = []

    def start(*extra: str, speed: float = 0.0, elf: Path = ROBOT_BASE_ELF) -> Harness:
        trace = tmp_path / f"trace{len(started)}.csv"
        proc = subprocess.Popen(
            [str(HARNESS), "--speed", str(speed), "--trace", str(trace),
             "--duration", "120", *extra, str(elf)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        assert proc.stdout is not None
        first = proc.stdout.readline().split()
        assert first[:1] == ["PTY"], f"harness said {first!r}"
        h = Harness(proc, first[1], trace)
        started.append(h)
        return h

    yield start
    for h in started:
        h.stop()


@pytest.fixture
def connect() -> Iterator[object]:
    clients: list[Client] = []

    def open_client(port: str) -> Client:
        c = Client(port)
        clients.append(c)
        return c

    yield open_client
    for c in clients:
        c.close()
