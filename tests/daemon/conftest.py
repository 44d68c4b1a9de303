"""Fixtures shared by the daemon's end-to-end tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from robotd.sim import SimBase


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimBase]:
    base = SimBase(link_path=tmp_path_factory.mktemp("sim") / "robot-base").start()
    try:
        yield base
    finally:
        base.close()
