"""The daemon with telemetry batches: firmware 1.1 sends every sample of a control period in one
frame and the controller integrates each; firmware 1.0 (one Telemetry per sample) still works,
and so does a daemon told not to ask for batches."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from robotd.core.controller import TickInput
from robotd.logs.reader import iter_records, open_log
from robotd.sim import SimBase

from .harness import Client, running_daemon


@pytest.fixture
def sim_factory(tmp_path: Path) -> Iterator[Any]:
    bases: list[SimBase] = []

    def make(batches: bool) -> SimBase:
        base = SimBase(link_path=tmp_path / f"robot-base-{len(bases)}",
                       telemetry_batches=batches).start()
        bases.append(base)
        return base

    try:
        yield make
    finally:
        for base in bases:
            base.close()


def drive_and_read(tmp: Path, sim: SimBase, *args: str) -> tuple[dict[str, Any], list[dict]]:
    """Drive an arc for 30 ticks; the status then, and every /control/input logged."""
    with running_daemon(tmp, sim.path, *args) as (daemon, client):
        status = daemon.status()
        _drive(client)
        truth = sim.snapshot().state.pose
        odom = client.rec["odom"].latest()
        assert math.hypot(odom["x"] - truth.x, odom["y"] - truth.y) < 0.01
        assert odom["x"] > 0.05  # it moved
        daemon.stop()
    inputs = []
    for path in sorted((tmp / "logs").glob("*.mcap")):
        inputs += [r for _m, r in iter_records(open_log(path), ["/control/input"])]
    return status, inputs


def _drive(client: Client) -> None:
    first = client.rec["odom"].latest()["tick"]
    while client.rec["odom"].latest()["tick"] < first + 30:
        client.put("cmd_vel", {"linear": 0.15, "angular": 0.8})
        client.wait_ticks(1)
    client.put("stop", b"")
    client.wait_mode("stop")
    client.wait_ticks(10)  # the wheels come to rest: odometry and truth are then comparable


def _stamps(inputs: list[dict]) -> list[int]:
    """Every sample's mcu_us, as the controller got them (the log writes steps back)."""
    stamps = []
    for r in inputs:
        tick_input = TickInput.from_dict(r)
        if tick_input.telemetry is not None:
            stamps += [e.mcu_us for e in tick_input.earlier] + [tick_input.telemetry.mcu_us]
    return stamps


def _assert_every_sample_once(inputs: list[dict]) -> None:
    """Every frame the device sent reached a tick (its seq numbers have no gap), and every
    sample of every frame is in a TickInput, once, in order."""
    stamps = _stamps(inputs)
    assert stamps == sorted(set(stamps))
    frames = [f for r in inputs for f in r["serial"]]
    # From the second second on: the Acks of Configure and ConfigureBatch, answered at
    # connect, are frames too.
    seqs = [f["seq"] for f in frames[20:]]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs)), seqs
    assert len(stamps) == sum(f.get("samples", 1) for f in frames)


def test_firmware_1_1_sends_every_sample_in_one_frame_per_tick(
    tmp_path: Path, sim_factory: Any
) -> None:
    status, inputs = drive_and_read(tmp_path, sim_factory(True))
    assert status["link"]["batches"] is True and status["link"]["firmware"] == "1.1.0"
    with_samples = [r for r in inputs if r["telemetry"] is not None]
    # A tick reads one frame: the five 20 ms samples of the period, and the one taken when the
    # frame was sent unless a scheduled one fell on that moment. A tick late by more than the
    # lead (10 ms) leaves its frame to the next tick (timing: only counted here, loosely).
    steady = with_samples[5:]  # after the ConfigureBatch's Ack
    frames = [f for r in steady for f in r["serial"]]
    assert len(frames) <= 1.3 * len(steady)  # firmware 1.0: five per tick
    assert all(f.get("samples", 1) <= 8 for f in frames)
    typical = [r for r in with_samples if len(r["serial"]) == 1 and len(r["earlier"]) in (4, 5)]
    assert len(typical) >= 0.5 * len(with_samples)
    _assert_every_sample_once(inputs)


@pytest.mark.parametrize("where", ["firmware 1.0", "[serial] telemetry_batches = false"])
def test_one_telemetry_per_sample_still_works(
    tmp_path: Path, sim_factory: Any, where: str
) -> None:
    args: tuple[str, ...] = ()
    if where.startswith("[serial]"):
        config = tmp_path / "robotd.toml"
        config.write_text("[serial]\ntelemetry_batches = false\n")
        args = ("--config", str(config))
    sim = sim_factory(where != "firmware 1.0")
    status, inputs = drive_and_read(tmp_path, sim, *args)
    assert status["link"]["batches"] is False
    with_samples = [r for r in inputs if r["telemetry"] is not None]
    assert with_samples and all("samples" not in f for r in with_samples for f in r["serial"])
    # Five frames per tick, of which the controller still integrates every sample.
    assert sum(len(r["earlier"]) >= 3 for r in with_samples) >= 0.8 * len(with_samples)
    _assert_every_sample_once(inputs)
