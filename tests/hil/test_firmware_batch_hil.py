"""robot_base 1.1 in simavr: ConfigureBatch and TelemetryBatch, against the real ELF.

As in test_firmware_hil.py, every time asserted is the device's (mcu_us stamps) or simulated
time (trace rows): the wall clock only paces the host where a test needs one.
"""

from __future__ import annotations

import itertools
import time
from bisect import bisect_left

import pytest
from hil_support import Client, Harness, TraceRow

from robotd.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Capability,
    Configure,
    ConfigureBatch,
    Error,
    ErrorCode,
    Frame,
    Hello,
    HelloRequest,
    MessageType,
    MotorCommand,
    ResetCounts,
    Telemetry,
    TelemetryBatch,
    TelemetryFlags,
    encode,
    encode_raw,
)

pytestmark = pytest.mark.timeout(600)  # may be the test that builds the harness and firmware

T_US = 20_000  # the default telemetry period
# The main loop's latency around a scheduled instant: under 10 us idle, ~0.1 ms when it is busy
# with a MotorCommand; a missed sample would leave a whole period.
JITTER_US = 1_000
Sample = tuple[int, int, int]


def boot(start_harness, connect, *args: str, speed: float = 0.0) -> tuple[Harness, Client]:
    h = start_harness(*args, speed=speed)
    c = connect(h.pty)
    c.wait_for(Hello)
    c.send(HelloRequest(PROTOCOL_VERSION))
    return h, c


def telemetry_frames(frames: list[Frame]) -> list[Telemetry | TelemetryBatch]:
    return [f.message for f in frames if isinstance(f.message, Telemetry | TelemetryBatch)]


def samples(frames: list[Frame]) -> list[Sample]:
    """Every sample the frames carry, in the order a host reads them."""
    out: list[Sample] = []
    for m in telemetry_frames(frames):
        out += [(m.mcu_us, m.left, m.right)] if isinstance(m, Telemetry) else m.samples()
    return out


def assert_each_sample_once(got: list[Sample], period_us: int = T_US) -> None:
    """Strictly increasing time (no sample twice) and never a scheduled sample missing: the
    schedule puts one every period, so no gap between neighbours is longer."""
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(got)]
    assert gaps and min(gaps) > 0, "samples out of order or repeated"
    assert max(gaps) <= period_us + JITTER_US, f"a sample is missing: gap {max(gaps)} us"


def index_of(c: Client, kind: type, seq: int, after: int) -> int:
    """Index in c.frames of the Ack/Error answering our frame ``seq``."""
    c.wait_for(kind, after=after)
    while True:
        for i, f in enumerate(c.frames[after:], after):
            m = f.message
            if isinstance(m, Ack) and kind is Ack and m.acked_seq == seq:
                return i
            if isinstance(m, Error) and kind is Error and m.rejected_seq == seq:
                return i
        c.poll()


def device_us(c: Client) -> int:
    frames = telemetry_frames(c.frames)
    return frames[-1].mcu_us if frames else 0


def run_until_us(c: Client, until_us: int, *, every: MotorCommand | None = None,
                 wall_period: float = 0.1, timeout: float = 60.0) -> int:
    """Read until the device clock passes ``until_us``; with ``every``, send it each
    ``wall_period`` s of wall time (a host on its own clock). Returns the commands sent."""
    deadline = time.monotonic() + timeout
    next_send = time.monotonic()
    sent = 0
    while device_us(c) < until_us:
        assert time.monotonic() < deadline, f"device clock stuck at {device_us(c)} us"
        if every is not None and time.monotonic() >= next_send:
            c.send(every)
            sent += 1
            next_send += wall_period
        c.poll()
    return sent


def arrivals_us(rows: list[TraceRow], reset_t: float, first_byte: int, n: int,
                size: int) -> list[int]:
    """Device time at which each of n frames of ``size`` bytes, sent back to back from the
    client's byte ``first_byte`` on, was complete (the trace row where rx_bytes reached it)."""
    rx = [r.rx_bytes for r in rows]
    out = []
    for k in range(1, n + 1):
        i = bisect_left(rx, first_byte + k * size)
        assert i < len(rows), "command bytes missing from the trace"
        out.append(round((rows[i].time_s - reset_t) * 1e6))
    return out


def test_hello_reports_1_1_0_with_telemetry_batch(start_harness, connect) -> None:
    _, c = boot(start_harness, connect)
    hello = c.frames[0].message
    assert isinstance(hello, Hello)
    assert (hello.fw_major, hello.fw_minor, hello.fw_patch) == (1, 1, 0)
    assert hello.capabilities == 0x001F
    assert hello.capabilities & Capability.TELEMETRY_BATCH


def test_batches_come_lead_before_each_command_and_every_frame_period(
    start_harness, connect
) -> None:
    # A host on its own (wall) clock: the harness in real time, rows every 1 ms of sim time.
    h, c = boot(start_harness, connect, "--trace-period", "0.001", speed=1.0)
    c.port.timeout = 0.001  # poll often: the host's commands keep close to its schedule
    c.run_until_mcu(0.2)
    mark_on = len(c.frames)
    on_ack = index_of(c, Ack, c.send(ConfigureBatch(frame_period_ms=100, lead_ms=10)), mark_on)
    t_on = device_us(c)
    first_command_byte = c.bytes_sent
    drive = MotorCommand(150, 150)
    n = run_until_us(c, t_on + 3_000_000, every=drive)  # commands every 100 ms (host time)
    t_stop = device_us(c)
    run_until_us(c, t_stop + 1_000_000)  # the host stops commanding
    mark_off = len(c.frames)
    off_ack = index_of(c, Ack, c.send(ConfigureBatch(0, 0)), mark_off)
    run_until_us(c, device_us(c) + 300_000)

    rows = h.trace()
    reset_t = h.reset_times()[-1]
    commands = arrivals_us(rows, reset_t, first_command_byte, n, len(encode(drive, 0)))
    batched = telemetry_frames(c.frames[on_ack:off_ack])
    assert batched and all(isinstance(m, TelemetryBatch) for m in batched)
    assert all(isinstance(m, Telemetry) for m in telemetry_frames(c.frames[:on_ack]))
    assert all(isinstance(m, Telemetry) for m in telemetry_frames(c.frames[off_ack:]))
    assert_each_sample_once(samples(c.frames))

    # Rule 1 in device time, within the trace's 1 ms rows: each frame F after the previous one
    # or, once a command came after that, F - L after the newest such command: while commands
    # come every F, that is L before the next one. (The frame just before the Ack of
    # ConfigureBatch(0, 0) sent the samples held then.)
    ruled = batched[:-1] if isinstance(c.frames[off_ack - 1].message, TelemetryBatch) else batched
    locked = 0
    for prev, frame in itertools.pairwise(ruled):
        since = [t for t in commands if prev.mcu_us < t <= frame.mcu_us]
        due = since[-1] + 90_000 if since else prev.mcu_us + 100_000
        locked += bool(since)
        if len(frame.steps) + 1 == 8 and frame.mcu_us < due:
            continue  # rule 2 came first (only if the host stalled for a while)
        assert due - 1_100 <= frame.mcu_us <= due + JITTER_US, (prev.mcu_us, since)
        assert frame.mcu_us - prev.mcu_us <= 200_000
    assert locked >= n // 2, f"only {locked} of {n} frames came F - L after their command"
    stopped = [m for m in batched if m.mcu_us > commands[-1] + 400_000]
    assert len(stopped) >= 5
    assert all(m.flags & TelemetryFlags.WATCHDOG_TRIPPED and m.pwm_left == 0 for m in stopped)

    # The counts are the wheels': the samples equal the model's counts at their instants.
    times = [r.time_s for r in rows]
    driving = [s for m in batched if m.mcu_us < t_stop for s in m.samples()]
    worst = 0
    for us, left, right in driving:
        row = rows[min(bisect_left(times, reset_t + us / 1e6), len(rows) - 1)]
        worst = max(worst, abs(row.count_left - left), abs(row.count_right - right))
    assert worst <= 2
    assert driving[-1][1] > driving[0][1] + 500 and driving[-1][2] > driving[0][2] + 500


def test_ack_follows_the_samples_held(start_harness, connect) -> None:
    """ResetCounts and ConfigureBatch first send what is held, then Ack: no sample from before
    the request comes after its Ack."""
    _, c = boot(start_harness, connect)
    # 100 ms steps do not fit a batch (rule 3), so from the first sample on, exactly one is
    # always held: each goes when the next is taken.
    slow = index_of(c, Ack, c.send(Configure(telemetry_period_ms=100, watchdog_ms=5000)), 0)
    c.send(ConfigureBatch(frame_period_ms=1000, lead_ms=0))
    c.send(MotorCommand(200, 200))
    run_until_us(c, 1_500_000)
    mark = len(c.frames)
    reset = index_of(c, Ack, c.send(ResetCounts()), mark)
    held = c.frames[reset - 1].message
    assert isinstance(held, TelemetryBatch) and not held.steps and held.left > 300
    assert all(s[1] > 300 for s in samples(c.frames[mark:reset]))
    c.wait_for(TelemetryBatch, after=reset + 1)  # sent as the next sample was held
    mark = len(c.frames)
    off = index_of(c, Ack, c.send(ConfigureBatch(0, 0)), mark)
    held = c.frames[off - 1].message
    assert isinstance(held, TelemetryBatch) and not held.steps
    run_until_us(c, device_us(c) + 500_000)
    after = samples(c.frames[reset:])
    assert after[0][1] < 150, "the first sample after the Ack is after the reset"
    assert all(b[1] > a[1] for a, b in itertools.pairwise(after)), "counting up from 0"
    assert all(isinstance(m, Telemetry) for m in telemetry_frames(c.frames[off:]))
    assert_each_sample_once(samples(c.frames[slow:]), 100_000)


@pytest.mark.parametrize(
    ("period_ms", "count"),
    [(5, 8), (100, 1)],
    ids=["eight_held_sends", "step_that_does_not_fit_sends_first"],
)
def test_batches_too_full_or_too_long_go_early(start_harness, connect, period_ms: int,
                                               count: int) -> None:
    # F = 1 s never comes due first: 8 samples of 5 ms (rule 2), or 100 ms steps, more than a
    # u16 of microseconds, so each held sample goes alone when the next is taken (rule 3).
    _, c = boot(start_harness, connect)
    c.send(Configure(telemetry_period_ms=period_ms, watchdog_ms=300))
    mark = len(c.frames)
    on = index_of(c, Ack, c.send(ConfigureBatch(frame_period_ms=1000, lead_ms=0)), mark)
    run_until_us(c, device_us(c) + 2_000_000)
    frames = telemetry_frames(c.frames[on:])
    assert len(frames) >= 10
    assert all(isinstance(m, TelemetryBatch) and len(m.steps) + 1 == count for m in frames)
    assert_each_sample_once(samples(c.frames[on:]), period_ms * 1000)


def test_configure_batch_rejects_bad_values_and_changes_nothing(start_harness, connect) -> None:
    _, c = boot(start_harness, connect)
    for frame_period_ms, lead_ms in [(9, 0), (1001, 0), (100, 100), (0, 1), (0xFFFF, 0xFFFF)]:
        mark = len(c.frames)
        seq = c.send(ConfigureBatch(frame_period_ms, lead_ms))
        err = c.frames[index_of(c, Error, seq, mark)].message
        assert (err.rejected_type, err.code) == (MessageType.CONFIGURE_BATCH,
                                                 ErrorCode.BAD_VALUE)
    mark = len(c.frames)
    c.send_raw(encode_raw(MessageType.CONFIGURE_BATCH, c.seq, b"\x64\x00"))
    assert c.wait_for(Error, after=mark).message.code == ErrorCode.BAD_LENGTH
    mark = len(c.frames)
    c.send(TelemetryBatch(0, 0, 0, 0, 0, 0, 0, steps=((1, 2, 3),)))  # a device->host type
    assert c.wait_for(Error, after=mark).message.code == ErrorCode.UNKNOWN_TYPE
    mark = len(c.frames)
    run_until_us(c, device_us(c) + 500_000)
    after = telemetry_frames(c.frames[mark:])
    assert len(after) >= 20 and all(isinstance(m, Telemetry) for m in after)
    assert any(m.flags & TelemetryFlags.RX_ERROR for m in telemetry_frames(c.frames))


def test_a_host_that_never_asks_gets_one_telemetry_per_sample(start_harness, connect) -> None:
    """A 1.0 host: HelloRequest, Configure, MotorCommands, never ConfigureBatch."""
    _, c = boot(start_harness, connect)
    cfg = index_of(c, Ack, c.send(Configure(telemetry_period_ms=20, watchdog_ms=5000)), 0)
    c.run_until_mcu(2.0, every=MotorCommand(120, -120), period=0.1)
    got = telemetry_frames(c.frames)
    assert len(got) >= 95 and all(isinstance(m, Telemetry) for m in got)
    assert_each_sample_once(samples(c.frames[cfg:]))
    spaced = [b.mcu_us - a.mcu_us for a, b in itertools.pairwise(got)]
    assert min(spaced) >= T_US - JITTER_US
