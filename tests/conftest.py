"""Shared pytest configuration. Fixture modules register themselves in ``pytest_plugins``."""

import os
import socket
import sys
from pathlib import Path
from typing import NoReturn

import pytest
from hypothesis import settings

pytest_plugins: list[str] = [
    "robotd.sim.pytest_plugin",
]


# Hypothesis's default 200 ms deadline per example is a wall-clock assertion: on a loaded
# machine (the suite runs on four workers over two cores) it fails code that is right.
settings.register_profile("robotd", deadline=None)
settings.load_profile("robotd")


def pick_free_port() -> int:
    """A free TCP port on loopback (tests never use any other address)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port() -> int:
    return pick_free_port()


def in_ci() -> bool:
    """CI (``.ci/run`` sets CI=true) has every tool and runs as root: nothing may be missing."""
    return bool(os.environ.get("CI"))


def unavailable(what: str, hint: str = "") -> NoReturn:
    """A tool or privilege a test needs is missing: a skip on a developer's machine, a failure
    in CI, so that a skip there can never hide a regression."""
    if in_ci():
        pytest.fail(f"{what} (CI is set: .ci/run must provide it)")
    # allowed at module level too: a module whose every test needs the tool says so once
    pytest.skip(f"{what}{f' ({hint})' if hint else ''}", allow_module_level=True)


def console_script(name: str) -> Path:
    """The installed console script ``name`` (robotd, robotctl) beside the test's Python."""
    path = Path(sys.executable).with_name(name)
    assert path.exists(), f"{path} missing: install the project (make venv)"
    return path
