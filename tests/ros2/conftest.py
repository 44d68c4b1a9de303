"""Fixtures of the ROS 2 bridge tests: the side venv, a router as rmw_zenohd, a ROS node."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import pick_free_port

from . import side_env
from .harness import RosNode, Router


@pytest.fixture(scope="session")
def side_python() -> Path:
    """The side venv's python. In CI (``CI`` set) a failure to build it fails the tests; on a
    machine without network it skips them, saying why."""
    try:
        return side_env.ensure()
    except (subprocess.CalledProcessError, OSError) as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"cannot build the ROS side venv at {side_env.location()}: {exc}")


@pytest.fixture
def router(side_python: Path) -> Iterator[Router]:
    r = Router(side_python, pick_free_port())
    try:
        yield r
    finally:
        r.kill()


@pytest.fixture
def ros_node(side_python: Path, router: Router) -> Iterator[RosNode]:
    node = RosNode(side_python, router.endpoint)
    try:
        yield node
    finally:
        node.kill()
