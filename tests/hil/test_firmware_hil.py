"""robot_base firmware in simavr: handshake, telemetry, PWM pins, encoders, watchdog, DTR reset.

Every time below is simulated time (MCU timestamps in telemetry, trace rows), so the assertions
hold however loaded the machine is; the harness runs flat out (--speed 0) unless a test needs
a wall-clock client.
"""

from __future__ import annotations

import bisect
import itertools
import math
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hil_support import HARNESS, ROBOT_BASE_ELF, Client, Harness, TraceRow

from robotd.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Configure,
    Error,
    ErrorCode,
    Hello,
    HelloRequest,
    MessageType,
    MotorCommand,
    Telemetry,
    TelemetryFlags,
)

# The first test builds the harness and the firmware (the session fixture `built`).
pytestmark = pytest.mark.timeout(600)

# The harness's default motor model (robot_hil --help): wheel rad/s = gain * (duty - d) / (1 - d)
GAIN, DEADBAND = 20.95, 25.0 / 255.0
TRACE_PERIOD = 0.005
WATCHDOG_S = 0.300
TELEMETRY_PERIOD_S = 0.020


def model_speed(duty_pos: float, duty_neg: float) -> float:
    u = duty_pos - duty_neg
    if abs(u) <= DEADBAND:
        return 0.0
    return math.copysign(GAIN * (abs(u) - DEADBAND) / (1 - DEADBAND), u)


def fast_pwm_duty(value: int) -> float:
    """analogWrite on timer 0 (pins 5, 6): fast PWM, high for OCR+1 of 256 ticks."""
    return (value + 1) / 256


def phase_correct_duty(value: int) -> float:
    """analogWrite on timers 1, 2 (pins 10, 11): 8-bit phase-correct PWM, OCR/255."""
    return value / 255


def rows_between(rows: list[TraceRow], t0: float, t1: float) -> list[TraceRow]:
    return [r for r in rows if t0 <= r.time_s <= t1]


def boot(start_harness, connect, *args: str, speed: float = 0.0) -> tuple[Harness, Client]:
    h = start_harness(*args, speed=speed)
    c = connect(h.pty)
    c.wait_for(Hello)
    return h, c


def _wait_until(pred, what: str, timeout: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.02)


def test_hello_on_open_and_on_request(start_harness, connect) -> None:
    h, c = boot(start_harness, connect)
    first = c.frames[0]
    assert isinstance(first.message, Hello), "the firmware's first frame after a reset is Hello"
    hello = first.message
    assert hello.protocol_version == PROTOCOL_VERSION
    assert (hello.telemetry_period_ms, hello.watchdog_ms) == (20, 300)
    # The harness prints RESET on its stdout, read by a thread: wait for the line to arrive.
    _wait_until(lambda: h.reset_times(), "the harness's RESET line")
    assert len(h.reset_times()) == 1, "opening the pty resets the chip once (DTR)"

    tel = c.wait_for(Telemetry).message
    assert tel.flags & TelemetryFlags.JUST_BOOTED
    mark = len(c.frames)
    c.send(HelloRequest(PROTOCOL_VERSION))
    assert c.wait_for(Hello, after=mark).message == hello
    after = len(c.frames)
    later = c.wait_for(Telemetry, after=after).message
    assert not later.flags & TelemetryFlags.JUST_BOOTED

    # A host speaking another protocol version is told so, not ignored.
    mark = len(c.frames)
    seq = c.send(HelloRequest(PROTOCOL_VERSION + 1))
    err = c.wait_for(Error, after=mark).message
    assert (err.rejected_type, err.rejected_seq) == (MessageType.HELLO_REQUEST, seq)
    assert err.code == ErrorCode.VERSION_MISMATCH


def test_telemetry_rate_follows_configure(start_harness, connect) -> None:
    _, c = boot(start_harness, connect)
    c.run_until_mcu(2.05)
    stamps = [t.mcu_us for t in c.telemetry() if t.mcu_us >= 50_000]
    window = [s for s in stamps if s <= 2_050_000]
    # 50 Hz on the MCU's own clock: 100 frames in 2 s, periods 20 ms.
    assert len(window) in (100, 101)
    periods = [b - a for a, b in itertools.pairwise(window)]
    assert all(19_800 <= p <= 20_300 for p in periods), (min(periods), max(periods))

    mark = len(c.frames)
    seq = c.send(Configure(telemetry_period_ms=50, watchdog_ms=300))
    ack = c.wait_for(Ack, after=mark).message
    assert (ack.acked_type, ack.acked_seq) == (MessageType.CONFIGURE, seq)
    c.run_until_mcu(4.2)
    slow = [t.mcu_us for t in c.telemetry()[mark:] if 2_200_000 <= t.mcu_us <= 4_200_000]
    assert len(slow) in (40, 41)

    mark = len(c.frames)
    c.send(Configure(telemetry_period_ms=1, watchdog_ms=300))  # below the 5 ms minimum
    assert c.wait_for(Error, after=mark).message.code == ErrorCode.BAD_VALUE


def _phase_checks(rows: list[TraceRow], t0: float, t1: float, left: int, right: int) -> None:
    """Steady state of one command: pins carry the command, wheels turn at the model speed."""
    steady = rows_between(rows, t1 - 0.3, t1)
    assert len(steady) >= 50
    want = {
        5: fast_pwm_duty(left) if left > 0 else 0.0,
        6: fast_pwm_duty(-left) if left < 0 else 0.0,
        10: phase_correct_duty(right) if right > 0 else 0.0,
        11: phase_correct_duty(-right) if right < 0 else 0.0,
    }
    for r in steady:
        for pin, duty in want.items():
            assert r.pwm[pin] == pytest.approx(duty, abs=1e-3), (r.time_s, pin)
    last = steady[-1]
    assert last.wheel_speed_left == pytest.approx(model_speed(want[5], want[6]), rel=0.01,
                                                  abs=0.01)
    assert last.wheel_speed_right == pytest.approx(model_speed(want[10], want[11]), rel=0.01,
                                                   abs=0.01)
    # Timer 0 really toggles its pins in simavr: the pin-level meter agrees with the registers.
    pin5 = sum(r.pin_level[5] for r in steady) / len(steady)
    pin6 = sum(r.pin_level[6] for r in steady) / len(steady)
    assert pin5 == pytest.approx(want[5], abs=0.01)
    assert pin6 == pytest.approx(want[6], abs=0.01)
    # Counts move with the command's sign on each side (forward counts up on both sides).
    d_left = steady[-1].count_left - steady[0].count_left
    d_right = steady[-1].count_right - steady[0].count_right
    assert (d_left > 0) - (d_left < 0) == (left > 0) - (left < 0)
    assert (d_right > 0) - (d_right < 0) == (right > 0) - (right < 0)


def test_motor_commands_drive_both_wheels_both_ways(start_harness, connect) -> None:
    h, c = boot(start_harness, connect, "--trace-period", str(TRACE_PERIOD))
    c.send(HelloRequest(PROTOCOL_VERSION))
    c.send(Configure(telemetry_period_ms=20, watchdog_ms=5000))  # the test paces itself
    c.wait_for(Ack)
    phases = [(150, -150), (-200, 90), (0, 0)]
    bounds = []
    t = c.run_until_mcu(0.2).mcu_us / 1e6
    for left, right in phases:
        mark = len(c.frames)
        seq = c.send(MotorCommand(left, right))
        tel = c.run_until_mcu(t + 1.2)
        applied = [f.message for f in c.frames[mark:] if isinstance(f.message, Telemetry)
                   and f.message.last_motor_seq == seq]
        assert applied, "telemetry acknowledges the command by its sequence number"
        assert (applied[-1].pwm_left, applied[-1].pwm_right) == (left, right)
        bounds.append((t, tel.mcu_us / 1e6))
        t = tel.mcu_us / 1e6
    reset_t = h.reset_times()[-1]
    rows = h.trace()
    for (left, right), (t0, t1) in zip(phases, bounds, strict=True):
        _phase_checks(rows, reset_t + t0, reset_t + t1, left, right)


def _count_at(rows: list[TraceRow], t: float) -> tuple[int, int, float]:
    """Model counts at sim time t (the row at or just after t), and the row's time."""
    times = [r.time_s for r in rows]
    i = min(bisect.bisect_left(times, t), len(rows) - 1)
    return rows[i].count_left, rows[i].count_right, rows[i].time_s


def test_telemetry_counts_equal_the_model(start_harness, connect) -> None:
    h, c = boot(start_harness, connect, "--trace-period", "0.001")
    c.send(Configure(telemetry_period_ms=20, watchdog_ms=5000))
    c.wait_for(Ack)
    # Commands every 20 ms, as the daemon sends them: each one writes PORTD/PORTB (analogWrite
    # of the idle pin), which is what injects false edges unless the pins are external (trap c).
    t = c.run_until_mcu(1.5, every=MotorCommand(255, -120), period=0.02).mcu_us / 1e6
    t = c.run_until_mcu(t + 1.0, every=MotorCommand(-90, 255), period=0.02).mcu_us / 1e6
    c.send(MotorCommand(0, 0))
    c.run_until_mcu(t + 1.0)  # wheels coast to a standstill
    reset_t = h.reset_times()[-1]
    rows = h.trace()
    tel = c.telemetry()
    moved = [m for m in tel if m.left or m.right]
    assert len(moved) > 100
    worst = 0
    for m in moved:
        left, right, _ = _count_at(rows, reset_t + m.mcu_us / 1e6)
        worst = max(worst, abs(left - m.left), abs(right - m.right))
    # Rows are 1 ms apart; at full speed a wheel makes ~1.3 counts per ms.
    assert worst <= 2
    # At rest they are equal exactly: no edge lost, no false edge (simavr trap c).
    final = rows[-1]
    assert (tel[-1].left, tel[-1].right) == (final.count_left, final.count_right)
    assert final.wheel_speed_left == pytest.approx(0, abs=0.05)
    assert tel[-1].left != 0 and tel[-1].right != 0


DRIVER = Path(__file__).with_name("drive_client.py")


def _spawn_driver(pty: str, timeout: float = 60.0) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, str(DRIVER), pty, "150", "150"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    # A deadline of its own: a driver that never drives had held the test to pytest's 600 s.
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        proc.kill()
        proc.wait()
        pytest.fail(f"the drive client did not drive within {timeout} s")
    assert proc.stdout.readline().strip() == "DRIVING"
    return proc


def test_watchdog_stops_motors_when_the_host_dies_and_restart_resumes(start_harness) -> None:
    # A real-time harness: the client is a separate process feeding commands on a wall clock.
    h = start_harness("--trace-period", str(TRACE_PERIOD), speed=1.0)
    driver = _spawn_driver(h.pty)
    _wait_rows(h, lambda rows: sum(1 for r in rows if r.pwm[5] > 0) > 100)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    _wait_rows(h, lambda rows: rows[-1].all_pwm_zero and not rows[-1].client
               and rows[-1].time_s > _last_rx_time(rows) + 0.5)

    rows = h.trace()
    last_rx = _last_rx_time(rows)
    driving = [r for r in rows if r.time_s <= last_rx and r.resets == 1]
    assert driving[-1].pwm[5] > 0 and driving[-1].pwm[10] > 0, "driving until the host died"
    stopped = next(r for r in rows if r.time_s > last_rx and r.all_pwm_zero)
    # Last command byte arrived in (last_rx - row period, last_rx]; PWM 0 on every pin
    # within the 300 ms watchdog plus one telemetry period, and not before the watchdog.
    assert stopped.time_s - last_rx >= WATCHDOG_S - TRACE_PERIOD
    assert stopped.time_s - last_rx <= WATCHDOG_S + TELEMETRY_PERIOD_S + TRACE_PERIOD
    assert all(r.all_pwm_zero for r in rows if r.time_s >= stopped.time_s)

    # A new host: the pty open resets the chip (DTR), and it drives again.
    driver = _spawn_driver(h.pty)
    try:
        _wait_rows(h, lambda rows: rows[-1].resets == 2 and rows[-1].pwm[5] > 0)
    finally:
        driver.kill()
        driver.wait()
    assert len(h.reset_times()) == 2
    assert "EXIT reason=signal" in h.stop()


def test_a_stream_of_requests_does_not_hold_the_watchdog_off(start_harness, connect) -> None:
    """Pings back to back, no MotorCommand after the first: the firmware read until its buffer
    was empty, and each Pong took as long on the wire as the next Ping, so loop() never
    reached the watchdog: PWM stayed on for 4x watchdog_ms. Now a pass reads what was there."""
    from robotd.protocol import Ping, encode

    h, c = boot(start_harness, connect, "--trace-period", str(TRACE_PERIOD), speed=1.0)
    c.send(HelloRequest(PROTOCOL_VERSION))
    c.send(MotorCommand(200, 200))
    sent = c.bytes_sent
    flood = b"".join(encode(Ping(k), k % 256) for k in range(200))
    end = time.monotonic() + 1.5  # at --speed 1, 1.5 s of device time
    while time.monotonic() < end:
        c.send_raw(flood)  # blocks while the device's buffer is full (the harness's XOFF)
        c.poll()
    rows = h.trace()
    command_in = next(r for r in rows if r.rx_bytes >= sent)
    assert rows[-1].rx_bytes > sent + 5 * len(flood), "the flood reached the device"
    stopped = next(r for r in rows if r.time_s > command_in.time_s and r.all_pwm_zero)
    assert command_in.pwm[5] > 0 or any(
        r.pwm[5] > 0 for r in rows_between(rows, command_in.time_s, stopped.time_s))
    assert stopped.time_s - command_in.time_s <= WATCHDOG_S + TELEMETRY_PERIOD_S + TRACE_PERIOD
    # and telemetry kept its period through the flood (it had fallen to 6 frames in 6 s)
    stamps = [t.mcu_us / 1e6 for t in c.telemetry()]
    span = stamps[-1] - stamps[0]
    assert span > 0.5 and len(stamps) >= 0.8 * span / TELEMETRY_PERIOD_S


def _last_rx_time(rows: list[TraceRow]) -> float:
    final = rows[-1].rx_bytes
    return next(r.time_s for r in rows if r.rx_bytes == final)


def _wait_rows(h: Harness, pred, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while True:
        rows = h.trace()
        if rows and pred(rows):
            return
        if time.monotonic() > deadline:
            raise AssertionError("trace condition not met")
        time.sleep(0.05)


def test_harness_rejects_bad_arguments(built) -> None:
    for args, word in [
        (["--speed", "fast", str(ROBOT_BASE_ELF)], "--speed"),
        (["--encoder-signs", "1,2", str(ROBOT_BASE_ELF)], "--encoder-signs"),
        (["--decode", "3", str(ROBOT_BASE_ELF)], "--decode"),
        (["/nonexistent/robot_base.elf"], "/nonexistent/robot_base.elf"),
        ([__file__], "ELF"),
    ]:
        done = subprocess.run([str(HARNESS), *args], capture_output=True, text=True, timeout=10)
        assert done.returncode == 2, args
        assert word in done.stderr, (args, done.stderr)
        assert "PTY" not in done.stdout


def test_a_hung_sketch_is_reset_by_the_hardware_watchdog(start_harness, connect,
                                                         hang_elf: Path) -> None:
    """The firmware's watchdog was a check inside loop(): a sketch that hung kept its last PWM
    (on a board without reset-on-open, for good). The AVR watchdog resets it within 250 ms,
    and its setup() starts with the motors off and says Hello."""
    from conftest import HANG_RIGHT_PWM

    h = start_harness("--trace-period", str(TRACE_PERIOD), elf=hang_elf)
    c = connect(h.pty)
    c.wait_for(Hello)
    for _ in range(20):  # driving, the host's watchdog fed
        c.send(MotorCommand(100, 100))
    c.run_until_mcu(0.2, every=MotorCommand(100, 100))
    c.poll()  # what came so far: the Hello below is the reset's
    c.send(MotorCommand(100, HANG_RIGHT_PWM))  # applied, then the sketch hangs
    c.wait_for(Hello, timeout=30)  # the boot Hello of the reset
    duty = phase_correct_duty(HANG_RIGHT_PWM)

    def is_hung(r: TraceRow) -> bool:
        return r.pwm[5] > 0 and abs(r.pwm[10] - duty) < 0.01

    _wait_rows(h, lambda rows: any(map(is_hung, rows)) and rows[-1].time_s
               > next(r for r in rows if is_hung(r)).time_s + 0.5)
    rows = h.trace()
    hung = next(r for r in rows if is_hung(r))
    stopped = next(r for r in rows if r.time_s > hung.time_s and r.all_pwm_zero)
    # the watchdog's 250 ms (its oscillator runs within about 10 %), then setup's zeros
    assert 0.2 <= stopped.time_s - hung.time_s <= 0.25 * 1.15 + 2 * TRACE_PERIOD, (hung, stopped)
    assert all(r.all_pwm_zero for r in rows if r.time_s >= stopped.time_s)
