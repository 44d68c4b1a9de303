"""The asyncio serial link against the simulated base (real pty, real time; counts, not timings)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from robotd.link import Link, LinkCounters, LinkError, LinkState, TelemetrySample
from robotd.protocol import (
    PROTOCOL_VERSION,
    Configure,
    Decoder,
    Frame,
    MotorCommand,
    Telemetry,
    TelemetryFlags,
    encode,
)
from robotd.protocol.receiver import Receiver
from robotd.sim import ByteFaults, SimBase, SimDevice

Factory = Callable[..., Any]


async def until(predicate: Callable[[], bool], timeout: float = 5.0) -> None:
    """Poll `predicate` until it holds; TimeoutError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout} s")
        await asyncio.sleep(0.005)


def receive(receiver: Receiver, data: bytes) -> list[Frame]:
    frames = receiver.feed(data)
    for frame in frames:
        receiver.track(frame)
    return frames


def applied(h: Any, seq: int | None) -> Callable[[], bool]:
    """The device's telemetry names MotorCommand `seq` as its last."""

    def check() -> bool:
        latest = h.link.latest_telemetry()
        return latest is not None and latest.telemetry.last_motor_seq == seq

    return check


def newer_than(h: Any, sample: TelemetrySample | None) -> Callable[[], bool]:
    """A sample newer than `sample` (or any, if None) is the link's latest."""

    def check() -> bool:
        latest = h.link.latest_telemetry()
        return latest is not None and (
            sample is None or latest.telemetry.mcu_us != sample.telemetry.mcu_us
        )

    return check


# ---------------------------------------------------------------- sans-I/O receiver
def test_receiver_with_1e3_corruption_accepts_no_bad_frame() -> None:
    """100 s of telemetry (5000 frames), 1e-3 of bytes corrupted: every accepted frame is one
    the device really sent, and the counters account for every lost one."""
    device = SimDevice()
    faults = ByteFaults(corrupt=1e-3, seed=11)
    clean = Decoder()
    receiver = Receiver()
    sent: list[Telemetry] = []
    accepted: list[Telemetry] = []
    for k in range(500):
        device.receive(encode(MotorCommand(200 if k % 50 < 25 else -120, 150), k % 256))
        device.advance(0.2)
        wire = device.take_output()
        sent += [f.message for f in clean.feed(wire) if isinstance(f.message, Telemetry)]
        accepted += [
            f.message
            for f in receive(receiver, faults.apply(wire))
            if isinstance(f.message, Telemetry)
        ]
    c = receiver.counters
    assert len(sent) == 5001  # one right after the boot Hello, then every 20 ms
    assert faults.corrupted > 50
    sent_set = set(sent)
    assert all(t in sent_set for t in accepted)  # nothing corrupted got through
    mcu = [t.mcu_us for t in accepted]
    assert mcu == sorted(mcu) and len(set(mcu)) == len(mcu)  # monotone, no duplicates
    lost = len(sent) + 1 - c.frames  # +1: the boot Hello
    assert lost > 0
    # Each rejected chunk is one error; a corrupted delimiter merges two frames into one.
    assert 0 < c.crc_errors + c.cobs_errors + c.decode_errors <= lost
    assert c.frames_missing == lost  # every lost frame shows up as a sequence gap
    assert c.telemetry == len(accepted)


def test_receiver_counts_sequence_gaps_and_restarts_on_hello() -> None:
    device = SimDevice()
    receiver = Receiver()
    receive(receiver, device.take_output())
    device.advance(0.1)
    out = device.take_output()
    frames = Decoder().feed(out)
    assert len(frames) == 6  # at 0 (after the boot Hello), 20, ... 100 ms
    # Drop the 2nd and 3rd frames on the floor.
    chunks = out.split(b"\x00")
    receive(receiver, b"\x00".join([chunks[0], chunks[3], chunks[4], b""]))
    assert receiver.counters.frames_missing == 2
    device.reboot()  # new Hello, seq restarts at 0: not a gap
    assert receiver.track(receive(receiver, device.take_output())[0]) == "boot"
    assert receiver.counters.frames_missing == 2


# ---------------------------------------------------------------- the real link
def test_link_reads_telemetry_at_the_telemetry_rate(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link() as h:
            got: list[TelemetrySample] = []
            h.link.on_telemetry = got.append
            start = h.sim.snapshot().telemetry_sent
            await h.wait_for(lambda: h.sim.snapshot().telemetry_sent - start >= 50)
            sent = h.sim.snapshot().telemetry_sent - start
            assert len(got) >= 0.8 * sent  # the rest still in flight
            latest = h.link.latest_telemetry()
            assert latest is not None and isinstance(latest.telemetry, Telemetry)
            await h.wait_for(newer_than(h, latest))
            mcu = [s.telemetry.mcu_us for s in got]
            assert mcu == sorted(mcu) and not any(s.rebooted for s in got)
            assert h.link.counters.crc_errors == 0 and h.link.counters.frames_missing == 0

    asyncio.run(main())


def test_motor_commands_reach_the_base_with_seq(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link() as h:
            seq = h.link.send_motor(180, -90)
            assert isinstance(seq, int)
            await h.wait_for(
                lambda: (
                    (s := h.link.latest_telemetry()) is not None
                    and s.telemetry.last_motor_seq == seq
                    and (s.telemetry.pwm_left, s.telemetry.pwm_right) == (180, -90)
                )
            )
            assert h.sim.snapshot().pwm == (180, -90)

            def moved() -> bool:  # both wheels' own forward sense
                counts = h.sim.snapshot().counts
                return counts[0] > 50 and counts[1] < -25

            # Keep commanding, as the control loop does, each one once it has been applied.
            while not moved():
                await h.wait_for(applied(h, h.link.send_motor(180, -90)))
            assert h.link.counters.writes >= 3  # HelloRequest + commands
            assert h.link.firmware_report.applying
            with pytest.raises(ValueError, match="left"):
                h.link.send_motor(40000, 0)

    asyncio.run(main())


def test_configure_request(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link() as h:
            ack = await h.link.configure(10, 1000)
            assert ack.acked_type == 0x03
            assert h.sim.snapshot().pwm == (0, 0)
            assert h.sim.device.telemetry_period_ms == 10
            with pytest.raises(LinkError, match="BAD_VALUE"):
                await h.link.configure(1, 300)
            assert any(kind == "device_error" for _, kind, _ in h.events)
            assert h.link.counters.acks_unmatched == 0
            assert h.link.up
            await h.link.close()
            with pytest.raises(LinkError, match="cannot send Configure"):
                await h.link.configure(20, 300)

    asyncio.run(main())


def test_unplug_reports_down_and_replug_reports_up(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link(loss_timeout=0.5) as h:
            # Up long enough that the replugged device's clock restarts below this one's.
            await h.wait_for(
                lambda: (s := h.link.latest_telemetry()) is not None
                and s.telemetry.mcu_us >= 300_000
            )
            t_unplug = time.monotonic()
            h.sim.unplug()
            t_down = await h.wait_state(up=False, after=t_unplug)
            _, _, reason = h.states[-1]
            assert "vanished" in reason or "port" in reason
            assert not h.link.up
            assert h.link.latest_telemetry() is None  # not of the connection that ended
            assert h.link.send_motor(10, 10) is None
            assert h.link.counters.writes_dropped == 1
            await h.wait_for(lambda: h.link.counters.open_failures >= 2)
            t_replug = time.monotonic()
            h.sim.replug()
            t_up = await h.wait_state(up=True, after=t_replug)
            assert t_unplug <= t_down < t_replug <= t_up
            assert t_down - t_unplug < 5.0  # measured: well under loss_timeout
            assert t_up - t_replug < 5.0  # measured: well under 1 s
            assert h.link.counters.reconnects == 1
            assert h.link.counters.losses == 1
            await h.wait_for(newer_than(h, None))
            # The replugged device booted: its counts restarted, the sample says so.
            await h.wait_for(lambda: h.link.counters.device_reboots == 1)
            assert any(kind == "device_rebooted" for _, kind, _ in h.events)

    asyncio.run(main())


def test_silent_telemetry_is_a_loss(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link(loss_timeout=0.3) as h:
            commands = h.sim.counters().motor_commands
            t0 = time.monotonic()
            h.sim.stall_telemetry(True)
            await h.wait_state(up=False, after=t0)
            assert "telemetry silent" in h.states[-1][2]
            # The port was still open: the link stopped the motors before closing it.
            await h.wait_for(lambda: h.sim.counters().motor_commands == commands + 1)
            assert h.sim.snapshot().pwm == (0, 0)
            h.sim.stall_telemetry(False)
            await h.wait_state(up=True, after=time.monotonic())
            await h.wait_for(newer_than(h, None))
            assert h.link.counters.device_reboots == 0  # its clock went on: not a reboot

    asyncio.run(main())


def test_version_mismatch_is_reported_not_fatal(sim_base: SimBase, sim_link: Factory) -> None:
    sim_base.set_protocol_version(PROTOCOL_VERSION + 1)

    async def main() -> None:
        async with sim_link(wait_up=False, backoff_max=0.2, mismatch_retry=0.2) as h:
            await h.wait_for(lambda: h.link.counters.version_mismatches >= 2)
            assert h.link.state is LinkState.VERSION_MISMATCH
            reason = h.link.reason
            assert f"version {PROTOCOL_VERSION + 1}" in reason
            assert f"version {PROTOCOL_VERSION}" in reason
            assert h.states and h.states[0][1] is False and "version" in h.states[0][2]
            assert any(kind == "version_mismatch" for _, kind, _ in h.events)
            assert h.link.latest_telemetry() is None
            # The right firmware is flashed: the link comes up by itself.
            sim_base.set_protocol_version(PROTOCOL_VERSION)
            await h.wait_state(up=True)
            assert h.link.hello is not None
            assert h.link.hello.protocol_version == PROTOCOL_VERSION

    asyncio.run(main())


def _cleared_in_epoch(got: list[TelemetrySample], epoch: int) -> bool:
    """A sample of `epoch` without JUST_BOOTED was delivered (the re-hello got through)."""
    return any(
        s.epoch == epoch and not s.telemetry.flags & TelemetryFlags.JUST_BOOTED for s in got
    )


def test_reboot_while_up_is_an_event(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link(configure=Configure(telemetry_period_ms=10, watchdog_ms=300)) as h:
            got: list[TelemetrySample] = []
            h.link.on_telemetry = got.append
            await h.wait_for(lambda: h.sim.device.telemetry_period_ms == 10)
            h.sim.reboot()
            await h.wait_for(lambda: h.link.counters.device_reboots == 1)
            assert any(kind == "device_rebooted" for _, kind, _ in h.events)
            # The link said hello again (clearing JUST_BOOTED) and re-sent its Configure.
            await h.wait_for(lambda: h.sim.device.telemetry_period_ms == 10)
            # Wait for DELIVERED samples of the new epoch: the simulator may have answered the
            # re-sent Configure while the samples it sent before are still unread in the pty
            # (a loaded host), and a pre-reboot sample also lacks JUST_BOOTED.
            await h.wait_for(lambda: _cleared_in_epoch(got, 1))
            assert h.link.counters.device_reboots == 1  # the re-hello reply is not a reboot
            assert h.link.up
            assert h.link.counters.frames_missing == 0
            # Exactly one sample says the counts restarted; all later ones carry the epoch.
            assert [s.epoch for s in got if s.rebooted] == [1]
            first = next(i for i, s in enumerate(got) if s.rebooted)
            assert all(s.epoch == 1 for s in got[first:])
            assert h.link.firmware_report.reboots == 1
            # A reboot whose Hello is lost is still seen, from the JUST_BOOTED flag.
            h.sim.set_drop(1.0)
            sent = h.sim.snapshot().telemetry_sent
            h.sim.reboot()
            await h.wait_for(lambda: h.sim.snapshot().telemetry_sent >= sent + 3)
            h.sim.set_drop(0.0)
            await h.wait_for(lambda: h.link.counters.device_reboots == 2)
            await h.wait_for(lambda: any(s.epoch == 2 for s in got))
            assert [s.epoch for s in got if s.rebooted] == [1, 2]

    asyncio.run(main())


def test_lost_host_commands_are_reported_then_recovery(sim_link: Factory) -> None:
    """The firmware's own telemetry shows its watchdog tripping while the host keeps sending:
    event firmware_not_applying and the report; when commands get through again, recovery."""

    async def main() -> None:
        async with sim_link() as h:
            async def control_loop() -> None:  # 10 Hz, as the daemon's
                while True:
                    h.link.send_motor(80, 80)
                    await asyncio.sleep(0.1)

            loop = asyncio.create_task(control_loop())
            try:
                await h.wait_for(lambda: h.sim.snapshot().pwm == (80, 80))
                h.sim.set_drop(1.0, to_device=True)
                await h.wait_for(lambda: not h.link.firmware_report.applying)
                report = h.link.firmware_report
                assert report.watchdog_tripped and not report.pwm_mismatch
                assert [k for _, k, _ in h.events if k.startswith("firmware")] == [
                    "firmware_not_applying"
                ]
                assert h.link.up  # telemetry still flows: the link itself is fine
                h.sim.set_drop(0.0, to_device=True)
                await h.wait_for(lambda: h.link.firmware_report.applying)
                assert [k for _, k, _ in h.events if k.startswith("firmware")] == [
                    "firmware_not_applying",
                    "firmware_applying",
                ]
                assert not h.link.firmware_report.watchdog_tripped
            finally:
                loop.cancel()

    asyncio.run(main())


def test_corrupted_line_over_the_pty(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link() as h:
            h.sim.set_corruption(1e-2)
            samples: list[TelemetrySample] = []
            h.link.on_telemetry = samples.append
            c = h.link.counters
            await h.wait_for(
                lambda: len(samples) > 20
                and c.crc_errors + c.cobs_errors + c.decode_errors > 0
                and c.frames_missing > 0
            )
            mcu = [s.telemetry.mcu_us for s in samples]
            assert mcu == sorted(mcu)
            assert all(s.telemetry.mcu_us % 20_000 == 0 for s in samples)
            assert not any(s.rebooted for s in samples)
            assert h.link.up

    asyncio.run(main())


def test_close_sends_zero_pwm_first(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link(configure=Configure(telemetry_period_ms=20, watchdog_ms=5000)) as h:
            await h.wait_for(lambda: h.sim.device.watchdog_ms == 5000)
            h.link.send_motor(150, 150)
            await h.wait_for(lambda: h.sim.snapshot().pwm == (150, 150))
            commands = h.sim.counters().motor_commands
            await h.link.close()
            assert h.link.state is LinkState.CLOSED
            await h.wait_for(lambda: h.sim.snapshot().pwm == (0, 0), timeout=2.0)
            assert h.sim.counters().motor_commands == commands + 1  # not the 5 s watchdog
            assert h.sim.counters().watchdog_trips == 0
            assert h.link.state is LinkState.CLOSED  # run() ended (close awaited it)
            assert h.link.counters.connects == 1
            assert h.link.zero_motors("again") is None  # the port is closed

    asyncio.run(main())


def test_cancelling_run_closes_the_port(sim_base: SimBase) -> None:
    async def main() -> None:
        states: list[tuple[bool, str]] = []
        link = Link(sim_base.path, on_state=lambda up, r: states.append((up, r)))
        task = asyncio.create_task(link.run())
        await until(lambda: link.up)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert link.state is LinkState.CLOSED
        assert states == [(True, states[0][1]), (False, "closed")]

    asyncio.run(main())
    # Another program can open the port now (exclusive lock released).
    import serial

    with serial.Serial(sim_base.path, exclusive=True):
        pass


def test_missing_device_keeps_retrying(tmp_path: Path) -> None:
    async def main() -> None:
        states: list[tuple[bool, str]] = []
        link = Link(
            str(tmp_path / "nope"),
            backoff_initial=0.01,
            backoff_max=0.05,
            on_state=lambda up, r: states.append((up, r)),
        )
        task = asyncio.create_task(link.run())
        await until(lambda: link.counters.open_failures >= 3)
        assert not task.done()
        assert link.state is LinkState.DOWN
        assert len(states) == 1 and "cannot open" in states[0][1]  # reported once, not spammed
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())


def test_a_port_that_is_no_tty_is_said_so(tmp_path: Path) -> None:
    """A regular file as the port read "Could not configure port: (25, 'Inappropriate ioctl
    for device')"."""
    regular = tmp_path / "regular"
    regular.write_bytes(b"")

    async def main() -> str:
        states: list[tuple[bool, str]] = []
        link = Link(str(regular), backoff_initial=0.01, backoff_max=0.05,
                    on_state=lambda up, r: states.append((up, r)))
        task = asyncio.create_task(link.run())
        await until(lambda: link.counters.open_failures >= 1 and states)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return states[0][1]

    reason = asyncio.run(main())
    assert "not a serial device" in reason and "/dev/ttyACM0" in reason, reason


@pytest.mark.parametrize(
    "name", ["loss_timeout", "handshake_timeout", "backoff_initial", "request_timeout"]
)
def test_bad_link_arguments(name: str) -> None:
    with pytest.raises(ValueError, match=name):
        Link("/dev/null", **{name: 0})


def test_counters_as_dict() -> None:
    d = LinkCounters(frames=3).as_dict()
    assert d["frames"] == 3 and "frames_missing" in d and "reconnects" in d


def test_device_reflashed_while_up(sim_link: Factory) -> None:
    async def main() -> None:
        async with sim_link(backoff_max=0.2, mismatch_retry=0.2) as h:
            t0 = time.monotonic()
            h.sim.set_protocol_version(PROTOCOL_VERSION + 1)  # reboots with the new firmware
            await h.wait_state(up=False, after=t0)
            reason = h.states[-1][2]
            assert f"version {PROTOCOL_VERSION + 1}" in reason
            assert f"version {PROTOCOL_VERSION}" in reason
            await h.wait_for(lambda: h.link.state is LinkState.VERSION_MISMATCH)
            assert h.link.counters.device_reboots == 1

    asyncio.run(main())


def test_cancelling_run_while_driving_sends_zero_first(sim_base: SimBase) -> None:
    """Cancellation (the daemon's TaskGroup shutting down) zeroes the motors by command, not by
    the firmware watchdog, and a cancelled link refuses further writes."""

    async def main() -> None:
        link = Link(sim_base.path, configure=Configure(telemetry_period_ms=20, watchdog_ms=5000))
        task = asyncio.create_task(link.run())
        await until(lambda: link.up and sim_base.device.watchdog_ms == 5000)
        link.send_motor(120, -120)
        await until(lambda: sim_base.snapshot().pwm == (120, -120))
        commands = sim_base.counters().motor_commands
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert link.send_motor(50, 50) is None  # the port is closed: nothing claims success
        await until(lambda: sim_base.snapshot().pwm == (0, 0))
        assert sim_base.counters().motor_commands == commands + 1
        assert sim_base.counters().watchdog_trips == 0

    asyncio.run(main())


def test_a_tty_that_hangs_up_as_it_opens_is_an_open_failure(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """pyserial's open raises termios.error (no OSError) when the tty hangs up during its
    set-up: it had escaped Link.run() and ended the daemon."""
    import termios

    from robotd import link as link_module

    def hangs_up(*args: Any, **kwargs: Any) -> Any:
        raise termios.error(5, "Input/output error")

    monkeypatch.setattr(link_module, "SerialPort", hangs_up)

    async def main() -> None:
        link = Link(str(tmp_path / "tty"), backoff_initial=0.01, backoff_max=0.05)
        task = asyncio.create_task(link.run())
        await until(lambda: link.counters.open_failures >= 2)
        assert not task.done() and "Input/output error" in link.reason
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
