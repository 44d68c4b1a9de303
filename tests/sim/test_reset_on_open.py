"""An Uno resets when its port is opened: ``SimBase(reset_on_open=True)`` does too, and the link
sees that reboot across a reconnect even when the device's clock had passed 2^31 us."""

from __future__ import annotations

import asyncio
import itertools
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial

from robotd.link import TelemetrySample
from robotd.protocol import PROTOCOL_VERSION, Decoder, Hello, HelloRequest, Telemetry, encode
from robotd.sim import SimBase, SimDevice

from .test_link import Factory

UPTIME_40_MIN_US = 2_400_000_000  # above 2^31: the int32 difference from ~0 reads positive


def _open(sim: SimBase) -> serial.Serial:
    return serial.Serial(sim.path, 115200, exclusive=True, timeout=0)


def _after_open(sim: SimBase, port: serial.Serial, dec: Decoder) -> list[object]:
    """Virtual clock: let the base see the open, then read what it sent (a Hello and a first
    Telemetry when it booted)."""
    msgs: list[object] = []
    deadline = time.monotonic() + 5.0
    while not any(isinstance(m, Telemetry) for m in msgs) and time.monotonic() < deadline:
        sim.advance(0.0)
        time.sleep(0.002)
        msgs += [f.message for f in dec.feed(port.read(65536))]
    return msgs


@pytest.fixture
def virtual_reset(tmp_path: Path) -> Iterator[SimBase]:
    sim = SimBase(link_path=tmp_path / "robot-base", realtime=False, reset_on_open=True)
    sim.start()
    yield sim
    sim.close()


def test_each_open_boots_the_device(virtual_reset: SimBase) -> None:
    sim = virtual_reset
    sim.advance(2.0)  # nobody listening: its output goes nowhere
    assert sim.counters().boots == 1
    dec = Decoder()
    with _open(sim) as port:
        msgs = _after_open(sim, port, dec)
        assert sim.counters().boots == 2
        assert isinstance(msgs[0], Hello)  # the boot Hello, and nothing sent before the open
        assert [m.mcu_us for m in msgs if isinstance(m, Telemetry)] == [0]
        port.write(encode(HelloRequest(PROTOCOL_VERSION), 0))
        sim.advance(1.0)
    sim.advance(1.0)  # closed: no reset at the close, an open resets
    assert sim.counters().boots == 2
    with _open(sim) as port:
        msgs = _after_open(sim, port, Decoder())
        assert sim.counters().boots == 3
        assert [m.mcu_us for m in msgs if isinstance(m, Telemetry)] == [0]  # clock from 0


def test_without_reset_on_open_the_device_runs_on(tmp_path: Path) -> None:
    """The default, which the tests of "link lost, same device" rely on."""
    sim = SimBase(link_path=tmp_path / "robot-base", realtime=False).start()
    try:
        with _open(sim):
            sim.advance(0.5)
        with _open(sim):
            sim.advance(0.5)
        assert sim.counters().boots == 1
    finally:
        sim.close()


def test_a_device_can_start_with_its_clock_high() -> None:
    device = SimDevice(start_mcu_us=UPTIME_40_MIN_US)
    assert device.mcu_us == UPTIME_40_MIN_US
    device.advance(0.5)
    assert device.mcu_us == UPTIME_40_MIN_US + 500_000
    device.boot()
    assert device.mcu_us == 0
    with pytest.raises(ValueError, match="start_mcu_us"):
        SimDevice(start_mcu_us=-1)


@pytest.fixture
def sim_base(tmp_path: Path) -> Iterator[SimBase]:
    """For ``sim_link``: a device up for 40 min, not yet resetting on open (the link's first
    open must not restart its clock)."""
    sim = SimBase(link_path=tmp_path / "robot-base", start_mcu_us=UPTIME_40_MIN_US)
    sim.start()
    try:
        yield sim
    finally:
        sim.close()


def test_a_reboot_on_reconnect_is_seen_after_40_minutes_of_uptime(sim_link: Factory) -> None:
    """The port reopened (a loss here; a jiggled cable in the field) resets the device: its
    clock restarts near 0 from above 2^31 us and its counts at 0. The first sample after says
    rebooted, and no sample of one epoch jumps by the counts it had."""

    async def main() -> None:
        async with sim_link(loss_timeout=0.3) as h:
            got: list[TelemetrySample] = []
            h.link.on_telemetry = got.append
            for _ in range(40):  # 2 s forward: some thousand counts
                h.link.send_motor(255, 255)
                await asyncio.sleep(0.05)
            await h.wait_for(lambda: h.sim.snapshot().pwm == (0, 0))  # the watchdog
            counts = got[-1].telemetry.left
            assert counts > 1000 and got[-1].telemetry.mcu_us > 0x8000_0000
            h.sim.set_reset_on_open(True)
            t0 = time.monotonic()
            h.sim.stall_telemetry(True)
            await h.wait_state(up=False, after=t0)
            # counted once the link is down: samples still came between the watchdog and the
            # stall (two busy cores had put one of them first among "after")
            before = len(got)
            h.sim.stall_telemetry(False)
            await h.wait_state(up=True, after=t0)
            await h.wait_for(lambda: len(got) > before + 5)
            assert h.sim.counters().boots == 2  # the reopen reset it
            after = got[before:]
            assert after[0].telemetry.mcu_us < 5_000_000  # restarted near 0
            for a, b in itertools.pairwise(got):
                if a.epoch == b.epoch:  # what a reader adds up as wheel motion
                    assert abs(b.telemetry.left - a.telemetry.left) < counts / 4, (a, b)
            assert [s.epoch for s in got if s.rebooted] == [1]
            assert after[0].rebooted and all(s.epoch == 1 for s in after)
            assert h.link.counters.device_reboots == 1
            assert any(kind == "device_rebooted" for _, kind, _ in h.events)

    asyncio.run(main())
