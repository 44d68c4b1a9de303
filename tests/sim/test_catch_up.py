"""A clock jump (host suspend, SIGSTOP) is caught up in closed form, the lock free between
chunks; the sim's ranges are one per setting and errors name what the user typed."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import serial

from robotctl.cli import main
from robotd.link_sections import SimSettings
from robotd.protocol import MotorCommand, encode
from robotd.sim import EncoderParams, MotorParams, SimBase, SimDevice, plant, pty_base
from robotd.sim.plant import PlantInput, PlantParams, PlantState, WheelState, step, step_long


def _moving_device() -> SimDevice:
    device = SimDevice()
    device.receive(encode(MotorCommand(200, 120), 1))
    device.advance(0.2)
    return device


def test_skipping_an_hour_lands_where_advancing_does() -> None:
    """The robot stops 0.3 s after its last command (the watchdog) and coasts: an hour
    skipped and 20 s advanced end at the same pose, with the same trip."""
    exact, skipped = _moving_device(), _moving_device()
    exact.advance(20.0)
    skipped.skip_to_us(skipped.sim_us + 3600 * 1_000_000)
    assert skipped.watchdog_tripped and skipped.pwm_history == exact.pwm_history
    assert skipped.truth() == pytest.approx(exact.truth(), abs=1e-9)
    assert skipped.counts() == exact.counts()
    assert skipped.counters.samples_skipped > 3600 * 50 - 50
    assert skipped.counters.samples_taken == 3600 * 50 + 11  # 0.2 s + 3600 s at 20 ms, + 1
    assert skipped.mcu_us == 3600_200_000  # its clock went on
    before = skipped.counters.telemetry_sent
    skipped.advance(0.1)
    assert skipped.counters.telemetry_sent == before + 5  # and its samples go on


def test_a_coasting_arc_is_exact_in_one_step() -> None:
    params = PlantParams()
    state = PlantState(left=WheelState(speed=12.0), right=WheelState(speed=-5.0))
    assert plant.one_arc(params, state, PlantInput())
    one = step_long(params, state, PlantInput(), 3.0)
    assert one.pose == pytest.approx(step(params, state, PlantInput(), 3.0).pose, abs=1e-9)
    held = PlantInput(100.0, 100.0)
    assert not plant.one_arc(params, state, held)  # accelerating: 1 ms steps


def test_a_clock_jump_is_caught_up_in_chunks_in_closed_form(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The thread caught an hour up in one locked advance (~45 s of 1 ms steps), and
    robotd's tick, calling truth() each 100 ms, waited for all of it."""
    sim = SimBase(link_path=tmp_path / "robot-base").start()
    spans: list[int] = []
    real_skip, real_advance = sim.device.skip_to_us, sim.device.advance_to_us

    def skip(end_us: int) -> None:
        spans.append(end_us - sim.device.sim_us)
        real_skip(end_us)

    def advance(end_us: int) -> None:
        spans.append(end_us - sim.device.sim_us)
        real_advance(end_us)

    substeps = [0]
    real_step = plant.step

    def counting(params, state, inputs, dt):  # type: ignore[no-untyped-def]
        substeps[0] += round(dt / params.step)
        return real_step(params, state, inputs, dt)

    try:
        with serial.Serial(sim.path, 115200, timeout=0) as port:
            port.write(encode(MotorCommand(200, 200), 1))
            deadline = time.monotonic() + 10
            while sim.snapshot().pwm != (200, 200):
                assert time.monotonic() < deadline, "the command applied"
                time.sleep(0.005)
            with sim._lock:  # the thread waits here: nothing runs between the patches
                monkeypatch.setattr(sim.device, "skip_to_us", skip)
                monkeypatch.setattr(sim.device, "advance_to_us", advance)
                monkeypatch.setattr(plant, "step", counting)
                gap_end = sim.device.sim_us + 3600 * 1_000_000
                sim._t0 -= 3600  # as if the machine had slept an hour
            sim._wake()
            deadline = time.monotonic() + 30
            while sim.snapshot().time * 1e6 < gap_end:
                assert time.monotonic() < deadline, "the hour not caught up"
                time.sleep(0.01)
                port.read(65536)
            snap = sim.snapshot()
    finally:
        sim.close()
    assert max(spans) <= pty_base._GAP_US  # no lock held over more than a chunk of it
    assert substeps[0] < 20_000  # the trip and the coast, not 3.6 million 1 ms steps
    assert snap.pwm == (0, 0) and sim.counters().watchdog_trips == 1
    assert snap.state.left.speed == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------ ranges

@pytest.mark.parametrize("noise", [0.0, 100.0, 100.5, 1e9, -1.0])
def test_encoder_noise_has_one_range(noise: float) -> None:
    """--encoder-noise 1e9 was taken while [simulation] encoder_noise stopped at 100."""
    def takes(make) -> bool:  # type: ignore[no-untyped-def]
        try:
            make()
        except ValueError:
            return False
        return True

    assert takes(lambda: EncoderParams(noise_std=noise)) == takes(
        lambda: SimSettings(encoder_noise=noise)) == (0 <= noise <= 100)


def test_a_supply_that_cannot_move_the_base_is_refused() -> None:
    with pytest.raises(ValueError, match=r"supply_voltage must be in \[3, 24\] V"):
        MotorParams(supply_voltage=0.001)
    assert MotorParams(supply_voltage=9).no_load_speed > 0


@pytest.mark.parametrize(("argv", "says"), [
    (["--supply", "0.001"], "--supply must be in [3, 24] V"),
    (["--encoder-noise", "1e9"], "--encoder-noise must be in [0, 100] counts"),
    (["--time-constant", "20"], "--time-constant must be in (0.0001, 10] s"),
    (["--counts-per-rev", "0.5"], "--counts-per-rev must be in [1, 1e+06] counts"),
    (["--radius", "3"], "--radius must be in (0, 1] m"),
    (["--gain", "50"], "--gain gives a no-load wheel speed of"),
    (["--link", ""], "--link needs a file name such as /tmp/robot-base, got ''"),
])
def test_robotctl_sim_names_the_flag(argv: list[str], says: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    """It had said `MotorParams.supply_voltage must be ...`, and `link path '.'` for ''."""
    try:
        code = main(["sim", *argv])
    except SystemExit as e:
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert says in err and "Params." not in err


def test_an_empty_link_path_is_refused_as_given(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"the link path is empty \(''\)"):
        SimBase(link_path="")
    with pytest.raises(ValueError, match="link_path"):
        SimSettings(link_path="")
