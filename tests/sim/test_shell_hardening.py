"""The simulated base's shell against bad paths, floods, failures and odd settings."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
import serial

from robotd.core.params import Geometry
from robotd.link_sections import SimSettings
from robotd.protocol import ConfigureBatch, HelloRequest, MotorCommand, Ping, encode
from robotd.sim import MotorParams, SimBase, SimDevice, pty_base, pty_support
from robotd.sim.plant import PlantParams, PlantState, WheelState, encoder_counts
from robotd.sim.settings import sim_plant


def _wait(condition, what: str, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.005)


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


# ------------------------------------------------------------------ the link path

def test_a_file_at_the_link_path_is_kept_and_refused(tmp_path: Path) -> None:
    """The base replaced whatever was there by its symlink and deleted it at close: a
    regular file, or as root a board's /dev/ttyACM0."""
    precious = tmp_path / "notes.txt"
    precious.write_text("precious")
    fds = _open_fds()
    with pytest.raises(FileExistsError, match="exists and is not a symlink"):
        SimBase(link_path=precious).start()
    assert precious.read_text() == "precious"
    assert _open_fds() <= fds + 2  # its wake pipe, until collected; no pty left open


@pytest.mark.parametrize("name", ["", "/", "adir", "missing/robot-base"])
def test_a_link_path_that_cannot_be_a_link_is_an_error_and_leaves_nothing(
        tmp_path: Path, name: str) -> None:
    (tmp_path / "adir").mkdir()
    link = tmp_path / name if name not in ("", "/") else Path(name)
    before = set(os.listdir(tmp_path))
    with pytest.raises((OSError, ValueError)):
        SimBase(link_path=link).start()
    assert set(os.listdir(tmp_path)) == before  # no stray .tmp symlink


def test_closing_one_base_leaves_the_link_another_took(tmp_path: Path) -> None:
    link = tmp_path / "robot-base"
    first = SimBase(link_path=link).start()
    second = SimBase(link_path=link).start()  # re-points it (a restart over a stale link)
    try:
        first.close()
        assert os.path.islink(link) and os.readlink(link) == second.pty_path
    finally:
        second.close()
    assert not os.path.lexists(link)


# ------------------------------------------------------------------ the real-time thread

def test_unplugged_the_thread_sleeps_instead_of_spinning(
        sim_base: SimBase, monkeypatch: pytest.MonkeyPatch) -> None:
    """Unpowered, no timer runs and its deadline stayed in the past: select(..., 0) in a loop,
    a whole core for as long as the base was unplugged."""
    timeouts: list[float] = []
    real_select = pty_base.select.select

    def counting(r, w, x, timeout):  # type: ignore[no-untyped-def]
        timeouts.append(timeout)
        return real_select(r, w, x, timeout)

    sim_base.unplug()
    monkeypatch.setattr(pty_base.select, "select", counting)
    _wait(lambda: len(timeouts) >= 5, "five passes of the I/O thread")
    assert min(timeouts[1:]) == pty_support._MAX_IDLE


def test_a_batch_due_between_samples_wakes_the_thread_on_time() -> None:
    """The thread slept to the next sample or the idle bound: a batch frame due between them
    left up to 10 ms late in real time."""
    device = SimDevice()
    device.receive(encode(HelloRequest(), 0) + encode(ConfigureBatch(100, 25), 1))
    batch_first = []
    for step in range(2000):  # 1 s in 0.5 ms steps, a MotorCommand every 100 ms + 0.5 ms
        if step % 200 == 1:
            device.receive(encode(MotorCommand(0, 0), 2 + step // 200))
        device.advance(0.0005)
        due = device.batcher.due_us()
        if due is not None and due < device.next_telemetry_us:
            batch_first.append(pty_base.idle_timeout(device)
                               == min(pty_support._MAX_IDLE, (due - device.sim_us) / 1e6))
    assert batch_first and all(batch_first)
    device.power_off()
    assert pty_base.idle_timeout(device) == pty_support._MAX_IDLE


def test_a_host_flooding_the_pty_does_not_stop_the_devices_clock(sim_base: SimBase) -> None:
    """The thread read until the pty was empty before looking at the clock: a flood of Pings
    froze device time, the PWM stayed past the watchdog and no telemetry went out."""
    stop = threading.Event()
    flood = b"".join(encode(Ping(token=k), k % 256) for k in range(2000))
    with serial.Serial(sim_base.path, 115200, timeout=0) as port:
        port.write(encode(MotorCommand(200, 200), 0))
        _wait(lambda: sim_base.snapshot().pwm == (200, 200), "the PWM applied")

        def write() -> None:
            fd = os.open(sim_base.path, os.O_WRONLY)
            try:
                while not stop.is_set():
                    os.write(fd, flood)
            finally:
                os.close(fd)

        def drain() -> None:  # the Pongs: the device's side stays writable
            while not stop.is_set():
                port.read(1 << 16)
                time.sleep(0.001)

        threads = [threading.Thread(target=f, daemon=True) for f in (write, drain)]
        for thread in threads:
            thread.start()
        try:
            _wait(lambda: sim_base.counters().frames_rx > 4000, "the flood to arrive")
            sent = sim_base.snapshot().telemetry_sent
            _wait(lambda: sim_base.snapshot().pwm == (0, 0), "the watchdog under the flood")
            _wait(lambda: sim_base.snapshot().telemetry_sent >= sent + 10, "telemetry")
        finally:
            stop.set()
            for thread in threads:
                thread.join(timeout=10)


def test_a_failure_on_the_thread_unplugs_the_base_and_is_kept(
        sim_base: SimBase, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """It had killed the thread and left the pty open and mute, a base that looked alive."""
    def broken(end_us: int) -> None:
        raise ValueError("a plant bug")

    monkeypatch.setattr(sim_base.device, "advance_to_us", broken)
    sim_base._wake()
    _wait(lambda: sim_base.failure is not None, "the thread to fail")
    assert isinstance(sim_base.failure, ValueError)
    assert not os.path.lexists(sim_base.path) and not sim_base.plugged
    assert any("simulated base failed" in r.getMessage() for r in caplog.records)
    with pytest.raises(RuntimeError, match="the simulated base failed"):
        sim_base.unplug()


def test_reboot_while_unplugged_waits_for_the_power(sim_base: SimBase) -> None:
    sim_base.unplug()
    sim_base.reboot()
    sim_base.set_protocol_version(1)
    assert not sim_base.device.powered and sim_base.counters().boots == 1
    sim_base.replug()
    assert sim_base.device.powered and sim_base.counters().boots == 2


# ------------------------------------------------------------------ settings

@pytest.mark.parametrize(("make", "match"), [
    (lambda: MotorParams(gain=1e306), "no-load wheel speed"),
    (lambda: MotorParams(time_constant=1e-9), "time_constant"),
    (lambda: MotorParams(supply_voltage=1e9), "supply_voltage"),
    (lambda: PlantParams(step=1e-12), "step"),
    (lambda: PlantParams(radius=3.0), "radius"),
])
def test_unphysical_plant_settings_are_refused(make, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_loads_and_protocol_versions_are_refused(sim_base: SimBase) -> None:
    with pytest.raises(ValueError, match="finite"):
        sim_base.set_load(float("nan"), 0.0)
    with pytest.raises(ValueError, match=r"0\.\.255"):
        sim_base.set_protocol_version(300)
    assert sim_base._thread is not None and sim_base._thread.is_alive()


def test_the_true_robot_is_the_controllers_on_each_side() -> None:
    """Only the left wheel's counts were used (rounded) and calibrated radius factors ignored:
    a right wheel of 748 counts simulated 374, and a calibrated robot drove off by its factor."""
    g = Geometry(counts_per_rev_left=374.6, counts_per_rev_right=748,
                 radius_factor_left=1.02, radius_factor_right=0.98)
    plant = sim_plant(SimSettings(), g)
    assert [e.counts_per_rev for e in plant.encoders] == [374.6, 748]
    assert plant.radii == pytest.approx((0.033 * 1.02, 0.033 * 0.98))
    turn = 2 * 3.141592653589793
    state = PlantState(left=WheelState(angle=10 * turn), right=WheelState(angle=10 * turn))
    assert encoder_counts(plant, state) == (3746, 7480)
    same = sim_plant(SimSettings(radius_left=0.03), Geometry())
    assert same.encoder_right is None and same.radii == (0.03, 0.033)
