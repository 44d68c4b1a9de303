"""The link's policy (LinkSession) driven purely by frames and made-up times: no port, no loop."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.protocol import (
    DELIMITER,
    PAYLOAD_SIZES,
    PROTOCOL_VERSION,
    Ack,
    Configure,
    Decoder,
    Error,
    ErrorCode,
    Frame,
    Hello,
    HelloRequest,
    LinkSession,
    LinkState,
    Message,
    MessageType,
    MotorCommand,
    Pong,
    Telemetry,
    TelemetryFlags,
    encode,
    encode_raw,
)
from robotd.protocol.actions import (
    Action,
    Close,
    Deliver,
    Rebooted,
    Report,
    Resolve,
    Send,
    StateChanged,
    TelemetrySample,
)
from robotd.sim import SimDevice

TRIPPED = int(TelemetryFlags.WATCHDOG_TRIPPED)
BOOTED = int(TelemetryFlags.JUST_BOOTED)
RX_ERROR = int(TelemetryFlags.RX_ERROR)
CFG = Configure(telemetry_period_ms=20, watchdog_ms=300)


def hello(version: int = PROTOCOL_VERSION, period_ms: int = 20) -> Hello:
    return Hello(version, 1, 2, 3, 0x000F, period_ms, 300)


def tel(
    mcu_us: int, flags: int = 0, last: int = 0, pwm: tuple[int, int] = (0, 0), counts: int = 0
) -> Telemetry:
    return Telemetry(mcu_us, counts, counts, flags, last, pwm[0], pwm[1])


class Device:
    """Numbers the device's frames as the firmware does (one counter, from 0 at boot)."""

    def __init__(self, seq: int = 1) -> None:
        self.seq = seq

    def frame(self, message: Message) -> Frame:
        frame = Frame(self.seq, message)
        self.seq = (self.seq + 1) % 256
        return frame

    def boot(self) -> Frame:
        self.seq = 0
        return self.frame(hello())


def sent(actions: Iterable[Action]) -> list[Message]:
    return [a.frame.message for a in actions if isinstance(a, Send) and a.frame is not None]


def of(actions: Iterable[Action], cls: type[Any]) -> list[Any]:
    return [a for a in actions if isinstance(a, cls)]


def kinds(actions: Iterable[Action]) -> list[str]:
    return [a.kind for a in actions if isinstance(a, Report)]


def up_session(
    configure: Configure | None = None, **kwargs: Any
) -> tuple[LinkSession, Device, list[Action]]:
    """A session that is up at t = 0 (a Hello reply, not a boot Hello)."""
    s = LinkSession("/dev/robot", configure=configure, **kwargs)
    dev = Device()
    actions = s.connected(0.0) + s.on_frame(dev.frame(hello()), 0.0)
    assert s.state is LinkState.UP
    return s, dev, actions


def deliver(s: LinkSession, dev: Device, t: Telemetry, now: float) -> tuple[Any, list[Action]]:
    actions = s.on_frame(dev.frame(t), now)
    samples = of(actions, Deliver)
    return (samples[0].sample if samples else None), actions


# ---------------------------------------------------------------- handshake
def test_handshake_ok_comes_up_and_configures() -> None:
    s = LinkSession("/dev/robot", configure=CFG)
    first = s.opening(0.0) + s.connected(0.0)
    assert first[0] == Send(DELIMITER)  # ends whatever partial frame the device holds
    assert sent(first) == [HelloRequest(PROTOCOL_VERSION)]
    assert s.state is LinkState.HANDSHAKE and not s.up
    assert s.next_deadline == pytest.approx(0.5)
    actions = s.on_frame(Device().frame(hello()), 0.1)
    assert of(actions, StateChanged) == [StateChanged(True, s.reason)]
    assert "firmware 1.2.3, protocol 1, telemetry every 20 ms" in s.reason
    assert sent(actions) == [CFG]
    assert s.hello == hello() and s.up
    assert s.counters.connects == 1 and s.counters.reconnects == 0
    # Up: the next deadline is the telemetry loss (or the Configure's answer, sooner).
    assert s.next_deadline == pytest.approx(0.6)


def test_handshake_retries_then_times_out() -> None:
    s = LinkSession("/dev/robot", handshake_timeout=0.5, handshake_deadline=2.0)
    requests = sent(s.connected(0.0))
    now = 0.0
    actions: list[Action] = []
    while s.state is LinkState.HANDSHAKE:
        deadline = s.next_deadline
        assert deadline is not None and deadline > now  # the shell never spins
        now = deadline
        actions = s.on_timer(now)
        requests += sent(actions)
    assert now == pytest.approx(2.0)
    assert requests == [HelloRequest(PROTOCOL_VERSION)] * 4  # at 0, 0.5, 1.0, 1.5
    assert kinds(actions) == ["handshake_timeout"]
    reason = "no Hello from /dev/robot within 2.0 s"
    assert of(actions, StateChanged) == [StateChanged(False, reason)]
    assert of(actions, Close) == [Close(s.reason, incompatible=False)]
    assert s.state is LinkState.DOWN and s.counters.handshake_failures == 1
    assert s.next_deadline is None
    assert s.last_error == s.reason


def test_stale_boot_hello_is_confirmed_and_the_reply_wins() -> None:
    # A boot Hello of the old firmware was buffered; the device now runs the right one.
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    dev = Device(seq=1)
    actions = s.on_frame(Frame(0, hello(PROTOCOL_VERSION + 1)), 0.05)
    assert sent(actions) == [HelloRequest(PROTOCOL_VERSION)]  # asked again
    assert s.state is LinkState.HANDSHAKE
    actions = s.on_frame(dev.frame(hello()), 0.06)
    assert s.up and s.counters.version_mismatches == 0
    # The other way round: a stale good boot Hello, the device now speaks version 2.
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    s.on_frame(Frame(0, hello()), 0.05)
    actions = s.on_frame(Frame(1, hello(PROTOCOL_VERSION + 1)), 0.06)
    assert s.state is LinkState.VERSION_MISMATCH
    assert kinds(actions) == ["version_mismatch"]


def test_boot_hello_without_reply_is_accepted_after_the_wait() -> None:
    s = LinkSession("/dev/robot", handshake_timeout=0.5)
    s.connected(0.0)
    s.on_frame(Frame(0, hello()), 0.2)
    assert s.next_deadline == pytest.approx(0.5)  # the retry, then the confirmation at 0.7
    assert sent(s.on_timer(0.5)) == [HelloRequest(PROTOCOL_VERSION)]
    assert s.next_deadline == pytest.approx(0.7)
    s.on_timer(0.7)
    assert s.up


def test_a_boot_hello_just_before_the_deadline_still_gets_its_wait() -> None:
    """At 4.8 s of a 5 s deadline: the session had given up at 5.0 with "no Hello", holding
    a compatible one (docs/link.md: or the boot Hello after one more handshake_timeout)."""
    s = LinkSession("/dev/robot", handshake_timeout=0.5, handshake_deadline=5.0)
    s.connected(0.0)
    for k in range(1, 10):
        s.on_timer(k * 0.5)
    assert sent(s.on_frame(Frame(0, hello()), 4.8)) == [HelloRequest(PROTOCOL_VERSION)]
    actions = s.on_timer(5.0)
    assert "handshake_timeout" not in kinds(actions) and s.state is LinkState.HANDSHAKE
    assert s.next_deadline == pytest.approx(5.3)
    s.on_timer(5.3)
    assert s.up and s.counters.handshake_failures == 0


def test_version_mismatch_is_reported_and_never_driven() -> None:
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    actions = s.on_frame(Frame(7, hello(PROTOCOL_VERSION + 1)), 0.1)
    assert kinds(actions) == ["version_mismatch"]
    detail = of(actions, Report)[0].detail
    assert "firmware 1.2.3" in detail
    assert f"version {PROTOCOL_VERSION + 1}" in detail and f"version {PROTOCOL_VERSION}" in detail
    assert of(actions, StateChanged) == [StateChanged(False, s.reason)]
    assert of(actions, Close) == [Close(s.reason, incompatible=True)]
    assert s.state is LinkState.VERSION_MISMATCH
    assert s.counters.version_mismatches == 1 and s.counters.handshake_failures == 1
    assert s.motor(10, 10, 0.2) == [] and s.counters.writes_dropped == 1
    assert s.zero_motors(0.2) == []  # not even a zero: it may not speak our MotorCommand


def test_error_version_mismatch_before_the_hello_reply() -> None:
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    err = Error(int(MessageType.HELLO_REQUEST), 0, int(ErrorCode.VERSION_MISMATCH))
    actions = s.on_frame(Frame(3, err), 0.01)
    assert kinds(actions) == ["device_error"]
    assert s.state is LinkState.HANDSHAKE  # the Hello that follows names the versions
    actions = s.on_frame(Frame(4, hello(PROTOCOL_VERSION + 1)), 0.02)
    assert s.state is LinkState.VERSION_MISMATCH
    assert f"version {PROTOCOL_VERSION + 1}" in s.reason


def test_a_mismatch_in_the_firmwares_order_keeps_the_versions_in_last_error() -> None:
    """The firmware sends its Hello, then the Error (as the simulator now does too): the
    Error's generic text had overwritten the one naming both versions."""
    device = SimDevice(protocol_version=PROTOCOL_VERSION + 1)
    device.take_output()
    device.receive(encode(HelloRequest(PROTOCOL_VERSION), 0))
    device.advance(0.001)
    # (and the boot sample, due at once: the firmware's first loop() takes one)
    frames = [f for f in Decoder().feed(device.take_output())
              if not isinstance(f.message, Telemetry)]
    assert [type(f.message) for f in frames] == [Hello, Error]
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    for f in frames:
        s.on_frame(f, 0.01)
    assert s.state is LinkState.VERSION_MISMATCH
    assert f"speaks serial protocol version {PROTOCOL_VERSION + 1}" in str(s.last_error)


def test_error_version_mismatch_while_up_drops_the_link() -> None:
    s, dev, _ = up_session()
    err = Error(int(MessageType.HELLO_REQUEST), 0, int(ErrorCode.VERSION_MISMATCH))
    actions = s.on_frame(dev.frame(err), 0.1)
    assert kinds(actions) == ["device_error", "version_mismatch"]
    assert of(actions, StateChanged) == [StateChanged(False, s.reason)]
    assert of(actions, Close)[0].incompatible
    assert s.counters.losses == 1
    # the Hello held is the one the link went up on, in our version: it names nothing
    assert s.reason.endswith(f"rejected protocol {PROTOCOL_VERSION}")
    assert "speaks serial protocol version" not in s.reason


def test_reflashed_while_up_is_a_reboot_and_a_mismatch() -> None:
    s, dev, _ = up_session()
    dev.seq = 0
    actions = s.on_frame(dev.frame(hello(PROTOCOL_VERSION + 1)), 0.1)
    assert s.state is LinkState.VERSION_MISMATCH
    assert s.reason.startswith("device rebooted: version mismatch")
    assert of(actions, Close)[0].incompatible
    assert s.counters.device_reboots == 1


# ---------------------------------------------------------------- requests and acks
def test_configure_on_connect_is_acked_by_seq() -> None:
    s, dev, actions = up_session(configure=Configure(telemetry_period_ms=200, watchdog_ms=1000))
    (cfg,) = [a.frame for a in of(actions, Send) if a.frame and a.frame.message.TYPE == 0x03]
    assert s.loss_after == 0.5
    # An Ack naming another seq is not this request's.
    assert s.on_frame(dev.frame(Ack(int(MessageType.CONFIGURE), cfg.seq + 1)), 0.01) == []
    assert s.counters.acks_unmatched == 1
    assert s.on_frame(dev.frame(Ack(int(MessageType.CONFIGURE), cfg.seq)), 0.02) == []
    assert s.loss_after == pytest.approx(0.6)  # 3 periods of the configured 200 ms
    # The same Ack again (duplicate): nothing pending any more.
    assert s.on_frame(dev.frame(Ack(int(MessageType.CONFIGURE), cfg.seq)), 0.03) == []
    assert s.counters.acks_unmatched == 2


def test_the_period_in_force_is_the_acknowledged_one_and_the_reason_says_it_is_asked() -> None:
    """The reason said "telemetry every 20 ms" (the Hello's default) while the configured 25 ms
    ran, and nothing said which period was in force."""
    s, dev, actions = up_session(configure=Configure(telemetry_period_ms=25, watchdog_ms=400))
    assert s.reason.endswith("telemetry every 20 ms (its default; asking 25 ms)")
    assert s.in_force == (20, 300)
    (cfg,) = [a.frame for a in of(actions, Send) if a.frame and a.frame.message.TYPE == 0x03]
    s.on_frame(dev.frame(Ack(int(MessageType.CONFIGURE), cfg.seq)), 0.02)
    assert s.in_force == (25, 400)
    same, _, _ = up_session(configure=CFG)  # asks what the device runs: nothing to say
    assert same.reason.endswith("telemetry every 20 ms")


def test_requests_resolve_out_of_order_and_only_once() -> None:
    s, dev, _ = up_session()
    r1, a1 = s.configure(Configure(10, 300), 0.1)
    r2, a2 = s.configure(Configure(50, 400), 0.1)
    seq1, seq2 = of(a1, Send)[0].frame.seq, of(a2, Send)[0].frame.seq
    assert r1 != r2 and seq1 != seq2
    ack2 = Ack(int(MessageType.CONFIGURE), seq2)
    assert s.on_frame(dev.frame(ack2), 0.11) == [Resolve(r2, ack2)]
    # Right seq, wrong type: not an answer to a Configure.
    assert s.on_frame(dev.frame(Ack(int(MessageType.RESET_COUNTS), seq1)), 0.12) == []
    ack1 = Ack(int(MessageType.CONFIGURE), seq1)
    assert s.on_frame(dev.frame(ack1), 0.13) == [Resolve(r1, ack1)]
    assert s.on_frame(dev.frame(ack1), 0.14) == []
    assert s.counters.acks_unmatched == 2
    assert s.loss_after == 0.5  # the period is the last acked request's


def test_refused_and_unanswered_requests() -> None:
    s, dev, actions = up_session(configure=CFG)
    cfg_seq = of(actions, Send)[-1].frame.seq
    bad = Error(int(MessageType.CONFIGURE), cfg_seq, int(ErrorCode.BAD_VALUE))
    actions = s.on_frame(dev.frame(bad), 0.01)
    # The session's own Configure: an event; and every device Error is one too.
    assert kinds(actions) == ["device_error", "configure_rejected"]
    assert "BAD_VALUE" in of(actions, Report)[1].detail
    assert s.last_error is not None and "BAD_VALUE" in s.last_error
    request, actions = s.configure(Configure(20, 300), 0.2)
    assert s.next_deadline == pytest.approx(0.5)  # loss deadline 0.5 < request's 0.7
    s.on_frame(dev.frame(tel(1000)), 0.3)
    assert s.next_deadline == pytest.approx(0.7)  # now the request's answer is due first
    (timeout,) = s.on_timer(0.7)
    assert timeout == Resolve(request, None, "no answer to Configure within 0.5 s")
    # Unknown codes and types are named, not fatal.
    actions = s.on_frame(dev.frame(Error(0x7E, 9, 200)), 0.8)
    assert of(actions, Report)[0].detail == "device rejected MessageType 0x7e seq 9: ErrorCode 0xc8"


def test_configure_while_down_fails_at_once_and_loss_fails_pending() -> None:
    s = LinkSession("/dev/robot")
    request, actions = s.configure(CFG, 0.0)
    assert actions == [Resolve(request, None, "link is closed: cannot send Configure")]
    s, _, _ = up_session()
    request, _ = s.configure(CFG, 0.1)
    actions = s.disconnected("port error: EIO", 0.2)
    assert actions[0] == Resolve(request, None, "link lost")
    assert of(actions, StateChanged) == [StateChanged(False, "port error: EIO")]
    assert s.state is LinkState.DOWN and s.counters.losses == 1
    assert s.disconnected("again", 0.3) == []  # only once per connection


# ---------------------------------------------------------------- telemetry and loss
def test_telemetry_only_while_up_and_loss_on_silence() -> None:
    s = LinkSession("/dev/robot")
    dev = Device()
    s.connected(0.0)
    assert s.on_frame(dev.frame(tel(1000)), 0.01) == []  # before the Hello: not delivered
    s.on_frame(dev.frame(hello()), 0.02)
    sample, _ = deliver(s, dev, tel(21000), 0.03)
    assert sample == TelemetrySample(tel(21000), 3, 0.03, rebooted=False, epoch=0)
    assert s.next_deadline == pytest.approx(0.53)
    assert s.on_timer(0.5) == []
    actions = s.on_timer(0.53)
    assert of(actions, StateChanged) == [StateChanged(False, s.reason)]
    assert s.reason.startswith("telemetry silent for 0.50 s")
    assert of(actions, Close) == [Close(s.reason)]
    # Until the port is closed, the shell may still stop the motors.
    assert sent(s.zero_motors(0.54)) == [MotorCommand(0, 0)]
    assert s.motor(10, 10, 0.54) == []
    s.disconnected("closed", 0.55)
    assert s.zero_motors(0.56) == []
    assert s.counters.losses == 1 and s.counters.telemetry == 2


def test_sequence_gaps_are_counted_and_a_boot_restarts_numbering() -> None:
    s, dev, _ = up_session()
    deliver(s, dev, tel(1000), 0.01)
    dev.seq += 3  # three device frames lost
    deliver(s, dev, tel(2000), 0.02)
    assert s.counters.frames_missing == 3
    s.on_frame(dev.boot(), 0.03)  # seq 0 after seq 5: a boot, not a gap
    assert s.counters.frames_missing == 3
    dev.seq = 255
    deliver(s, dev, tel(3000), 0.04)
    actions = s.on_frame(dev.frame(hello()), 0.05)  # seq 0 after 255: a reply
    assert not of(actions, Rebooted)


def test_a_repeated_or_reordered_frame_is_no_gap_and_a_repeat_is_not_judged_twice() -> None:
    """A repeated seq had counted 255 frames missing, a swap 256; and a repeated tripped
    sample counted twice toward the firmware verdict, which needs two."""
    s, dev, _ = up_session()
    deliver(s, dev, tel(1000), 0.01)
    seq = dev.seq
    dev.seq = seq - 1
    _, repeat = deliver(s, dev, tel(1000), 0.02)  # the same seq again
    assert not of(repeat, Deliver)
    assert (s.counters.frames_missing, s.counters.frames_repeated) == (0, 1)
    dev.seq = seq + 1
    deliver(s, dev, tel(3000), 0.03)  # one skipped ...
    dev.seq = seq
    deliver(s, dev, tel(2000), 0.04)  # ... arrives late: behind, delivered, no gap
    dev.seq = seq + 2
    deliver(s, dev, tel(4000), 0.05)
    assert s.counters.frames_missing == 2 and s.counters.frames_behind == 1


def test_motor_seq_and_int16_check() -> None:
    s, _, _ = up_session()
    a = s.motor(100, -100, 0.1)
    assert a[0].data == encode(MotorCommand(100, -100), a[0].frame.seq)
    b = s.motor(0, 0, 0.2)
    assert b[0].frame.seq == (a[0].frame.seq + 1) % 256
    with pytest.raises(ValueError, match="left"):
        s.motor(40000, 0, 0.3)


# ---------------------------------------------------------------- reboots
def test_reboot_by_boot_hello() -> None:
    s, dev, _ = up_session(configure=CFG)
    deliver(s, dev, tel(5_000_000, counts=1000), 0.1)
    actions = s.on_frame(dev.boot(), 0.2)
    assert kinds(actions) == ["device_rebooted"]
    assert of(actions, Rebooted) == [Rebooted("boot Hello", 1)]
    assert sent(actions) == [HelloRequest(PROTOCOL_VERSION), CFG]  # hello again, configure
    first, actions = deliver(s, dev, tel(20_000, flags=BOOTED), 0.21)
    assert first.rebooted and first.epoch == 1
    assert not kinds(actions)  # the clock went back too, but that is the same reboot
    second, _ = deliver(s, dev, tel(40_000), 0.22)
    assert not second.rebooted and second.epoch == 1
    assert s.counters.device_reboots == 1 and s.firmware_report.reboots == 1


def test_reboot_by_just_booted_flag() -> None:
    s, dev, _ = up_session()
    # In flight before our HelloRequest reached it: still set; not a reboot.
    sample, actions = deliver(s, dev, tel(1_000, flags=BOOTED), 0.01)
    assert not sample.rebooted and not kinds(actions)
    deliver(s, dev, tel(2_000), 0.02)  # cleared
    # The boot Hello was lost; the flag is set again, and the clock did not go back.
    dev.seq = 1
    sample, actions = deliver(s, dev, tel(3_000, flags=BOOTED), 0.03)
    assert kinds(actions) == ["device_rebooted"] and sample.rebooted
    assert "JUST_BOOTED" in of(actions, Rebooted)[0].why
    assert sent(actions) == [HelloRequest(PROTOCOL_VERSION)]
    sample, actions = deliver(s, dev, tel(4_000, flags=BOOTED), 0.04)  # still set: same boot
    assert not kinds(actions) and not sample.rebooted


def test_reboot_by_clock_going_back_but_not_by_a_wrap() -> None:
    s, dev, _ = up_session()
    deliver(s, dev, tel(0xFFFF_F000), 0.01)
    sample, actions = deliver(s, dev, tel(0x0000_1000), 0.02)  # wrapped forward 8 ms
    assert not kinds(actions) and not sample.rebooted
    sample, actions = deliver(s, dev, tel(0x0000_0800), 0.03)
    assert kinds(actions) == ["device_rebooted"] and sample.rebooted and sample.epoch == 1
    assert "clock went back" in of(actions, Rebooted)[0].why


def test_reboot_between_connections_flags_the_first_sample() -> None:
    s, dev, _ = up_session(configure=CFG)
    deliver(s, dev, tel(9_000_000), 0.1)
    s.disconnected("device vanished", 0.2)
    s.connected(1.0)
    s.on_frame(dev.frame(hello()), 1.1)
    sample, actions = deliver(s, dev, tel(300_000), 1.2)
    assert sample.rebooted and kinds(actions) == ["device_rebooted"]
    assert sent(actions) == []  # this connection's handshake already said hello and configured
    assert s.counters.reconnects == 1


# ---------------------------------------------------------------- the firmware's own report
def drive(s: LinkSession, now: float, pwm: tuple[int, int] = (100, 100)) -> int:
    (send,) = s.motor(pwm[0], pwm[1], now)
    return send.frame.seq


def test_watchdog_trip_while_commanding_is_not_applying_then_recovers() -> None:
    s, dev, _ = up_session()
    seqs = [drive(s, t) for t in (0.0, 0.1, 0.2)]
    _, actions = deliver(s, dev, tel(10_000, last=seqs[0], pwm=(100, 100)), 0.05)
    assert not kinds(actions) and s.firmware_report.applying
    # The device got only the first command; the next two (0.1 s later) were lost.
    _, a1 = deliver(s, dev, tel(320_000, flags=TRIPPED, last=seqs[0]), 0.35)
    assert not kinds(a1)  # one sample is not enough
    _, a2 = deliver(s, dev, tel(340_000, flags=TRIPPED, last=seqs[0]), 0.37)
    assert kinds(a2) == ["firmware_not_applying"]
    assert "watchdog tripped" in of(a2, Report)[0].detail
    report = s.firmware_report
    assert not report.applying and report.watchdog_tripped and not report.pwm_mismatch
    # Commands arrive again.
    last = drive(s, 0.4)
    _, a3 = deliver(s, dev, tel(420_000, last=last, pwm=(100, 100)), 0.42)
    _, a4 = deliver(s, dev, tel(440_000, last=last, pwm=(100, 100)), 0.44)
    assert not kinds(a3) and kinds(a4) == ["firmware_applying"]
    report = s.firmware_report
    assert report.applying and not report.watchdog_tripped


def test_watchdog_trip_after_the_host_went_quiet_is_no_fault() -> None:
    s, dev, _ = up_session()
    only = drive(s, 0.0)
    for k in range(5):
        _, actions = deliver(s, dev, tel(400_000 + k, flags=TRIPPED, last=only), 0.4 + k / 50)
        assert not kinds(actions)
    assert s.firmware_report.applying
    # And a trip seen before any of our commands arrived proves nothing either.
    s, dev, _ = up_session()
    drive(s, 0.0)
    _, actions = deliver(s, dev, tel(5_000, flags=TRIPPED), 0.01)
    _, actions = deliver(s, dev, tel(25_000, flags=TRIPPED), 0.03)
    assert not kinds(actions)


def test_no_command_ever_arriving_is_not_applying() -> None:
    s, dev, _ = up_session()
    events: list[str] = []
    for k in range(8):
        now = k * 0.1
        drive(s, now)
        _, actions = deliver(s, dev, tel(k * 100_000 + 1, flags=TRIPPED, last=200), now + 0.01)
        events += kinds(actions)
    assert events == ["firmware_not_applying"]
    assert s.firmware_report.watchdog_tripped


def test_pwm_mismatch_for_the_acknowledged_command() -> None:
    s, dev, _ = up_session()
    seq = drive(s, 0.0, (100, -300))  # the firmware clamps to -255
    _, actions = deliver(s, dev, tel(10_000, last=seq, pwm=(100, -255)), 0.01)
    _, actions = deliver(s, dev, tel(30_000, last=seq, pwm=(100, -255)), 0.03)
    assert not kinds(actions) and not s.firmware_report.pwm_mismatch
    _, a1 = deliver(s, dev, tel(50_000, flags=RX_ERROR, last=seq, pwm=(0, 0)), 0.05)
    _, a2 = deliver(s, dev, tel(70_000, last=seq, pwm=(0, 0)), 0.07)
    assert not kinds(a1) and kinds(a2) == ["firmware_not_applying"]
    detail = of(a2, Report)[0].detail
    assert "PWM (0, 0)" in detail and "(100, -255)" in detail
    assert "1 Telemetry samples reported host frames dropped" in detail
    report = s.firmware_report
    assert not report.applying and report.pwm_mismatch and report.host_frames_dropped == 1


def test_one_odd_sample_never_flips_the_verdict() -> None:
    s, dev, _ = up_session()
    events: list[str] = []
    for k in range(20):
        now = k * 0.02
        seq = drive(s, now, (50, 50))
        pwm = (0, 0) if k == 7 else (50, 50)  # one sample in flight at a change
        _, actions = deliver(s, dev, tel(k * 20_000, last=seq, pwm=pwm), now + 0.005)
        events += kinds(actions)
    assert events == [] and s.firmware_report.applying


def test_host_frames_dropped_are_counted() -> None:
    s, dev, _ = up_session()
    for k in range(3):
        deliver(s, dev, tel(k * 20_000, flags=RX_ERROR), k * 0.02)
    assert s.firmware_report.host_frames_dropped == 3
    assert s.firmware_report.applying  # a lost frame alone is repaired by the next command


# ---------------------------------------------------------------- against the firmware model
def pump(s: LinkSession, dev: SimDevice, actions: list[Action], drop_to_device: bool) -> None:
    for a in actions:
        if isinstance(a, Send) and not drop_to_device:
            dev.receive(a.data)


def test_against_the_simulated_firmware_in_virtual_time() -> None:
    """Session and SimDevice (both sans-I/O) in 10 ms steps: up, configured, driving; host
    frames lost -> not applying; back -> applying; a reboot -> one flagged sample."""
    s = LinkSession("/dev/sim", configure=Configure(telemetry_period_ms=10, watchdog_ms=200))
    dev = SimDevice()
    events: list[str] = []
    samples: list[TelemetrySample] = []
    lose = False
    now = 0.0
    actions = s.connected(now)
    for step in range(1, 301):
        pump(s, dev, actions, lose)
        dev.advance(0.01)
        now = step * 0.01
        actions = s.receive(dev.take_output(), now) + s.on_timer(now)
        if step % 10 == 0:  # a 100 ms control loop
            actions += s.motor(60, -60, now)
        events += kinds(actions)
        samples += [a.sample for a in of(actions, Deliver)]
        if step == 100:
            assert s.up and dev.telemetry_period_ms == 10 and dev.pwm == (60, -60)
            assert s.firmware_report.applying
            lose = True
        if step == 150:
            assert events == ["firmware_not_applying"]
            assert not s.firmware_report.applying and s.firmware_report.watchdog_tripped
            lose = False
        if step == 200:
            assert events == ["firmware_not_applying", "firmware_applying"]
            dev.reboot()
    assert events[2:] == ["device_rebooted"]
    assert [x.epoch for x in samples if x.rebooted] == [1]
    assert s.up and s.counters.device_reboots == 1 and dev.telemetry_period_ms == 10
    assert s.counters.frames_missing == 0 and s.counters.crc_errors == 0


# ---------------------------------------------------------------- hostile input
@settings(max_examples=300, deadline=None)
@given(chunks=st.lists(st.binary(max_size=64), max_size=20), up=st.booleans())
def test_garbage_bytes_never_raise(chunks: list[bytes], up: bool) -> None:
    s = up_session()[0] if up else LinkSession("/dev/robot")
    if not up:
        s.connected(0.0)
    for k, chunk in enumerate(chunks):
        s.receive(chunk, k * 0.01)
        s.on_timer(k * 0.01)
    assert s.counters.bytes_rx == sum(map(len, chunks))


_DEVICE_TYPES = [t for t in MessageType if t & 0x80] + [MessageType.MOTOR_COMMAND, 0x7F]


@settings(max_examples=300, deadline=None)
@given(
    frames=st.lists(
        st.tuples(
            st.sampled_from(_DEVICE_TYPES),
            st.integers(0, 255),
            st.binary(min_size=19, max_size=19),
        ),
        max_size=30,
    ),
    configure=st.booleans(),
)
def test_any_well_formed_frame_sequence_never_raises(
    frames: list[tuple[int, int, bytes]], configure: bool
) -> None:
    """Valid frames with arbitrary contents and order (Hellos of any version, Acks and Errors
    for anything, clocks jumping): the session never raises and never spins its timers."""
    s, _, _ = up_session(configure=CFG if configure else None)
    now = 0.0
    for type_, seq, payload in frames:
        size = PAYLOAD_SIZES.get(type_, 0)  # type: ignore[call-overload]
        good = Decoder().feed(encode_raw(int(type_), seq, payload[:size]))
        for frame in good:
            s.on_frame(frame, now)
        now += 0.01
        s.motor(1, 1, now)
        s.on_timer(now)
        deadline = s.next_deadline
        assert deadline is None or deadline > now  # the shell's timer wait always advances
    assert isinstance(s.firmware_report.applying, bool)


def test_pong_and_echoed_host_frames_are_ignored() -> None:
    s, dev, _ = up_session()
    assert s.on_frame(dev.frame(Pong(5)), 0.1) == []
    assert s.on_frame(dev.frame(MotorCommand(1, 2)), 0.1) == []
    assert s.up


def test_a_clock_compared_after_half_its_wrap_proves_nothing() -> None:
    s, dev, _ = up_session()
    deliver(s, dev, tel(0x9000_0000), 0.1)
    s.disconnected("device vanished", 1.0)
    s.connected(2400.0)  # 40 min later: the same device, its clock ran on past 2^31 us
    s.on_frame(dev.frame(hello()), 2400.0)
    sample, actions = deliver(s, dev, tel(0x9000_0000 + 2_400_000_000 - 2**32), 2400.1)
    assert not kinds(actions) and not sample.rebooted


def test_error_version_mismatch_and_no_hello_is_a_mismatch_at_the_deadline() -> None:
    s = LinkSession("/dev/robot", handshake_deadline=1.0)
    s.connected(0.0)
    err = Error(int(MessageType.HELLO_REQUEST), 0, int(ErrorCode.VERSION_MISMATCH))
    s.on_frame(Frame(3, err), 0.01)
    s.on_timer(0.5)
    actions = s.on_timer(1.0)
    assert kinds(actions) == ["version_mismatch"] and s.state is LinkState.VERSION_MISMATCH
    assert of(actions, Close)[0].incompatible


@pytest.mark.parametrize(("period_ms", "loss_after"), [(0, 0.5), (65535, 3.0)])
def test_a_hostile_hello_period_cannot_disable_loss_detection(
    period_ms: int, loss_after: float
) -> None:
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    s.on_frame(Frame(1, hello(period_ms=period_ms)), 0.0)
    assert s.up and s.loss_after == pytest.approx(loss_after)


def test_a_reboot_before_the_configure_was_answered_reports_no_rejection() -> None:
    """The Configure asked before the reboot stayed pending though it was asked again and
    acked: its timeout reported `configure_rejected` for settings the device then ran."""
    cfg = Configure(50, 300)
    s, dev, actions = up_session(configure=cfg)
    assert sent(actions)[-1] == cfg
    actions = s.on_frame(dev.boot(), 0.1)  # a brownout: the boot Hello, no Ack
    assert "device_rebooted" in kinds(actions)
    again = next(a.frame.seq for a in actions if isinstance(a, Send) and a.frame is not None
                 and isinstance(a.frame.message, Configure))
    s.on_frame(dev.frame(Ack(int(MessageType.CONFIGURE), again)), 0.11)
    reports: list[str] = []
    for k in range(1, 10):
        now = 0.1 + k * 0.05
        s.on_frame(dev.frame(tel(round(now * 1e6))), now)
        reports += kinds(s.on_timer(now))
    assert "configure_rejected" not in reports


def test_a_device_without_configure_is_not_sent_one_and_its_own_settings_are_said() -> None:
    """Spec §6: senders check capabilities first. A Configure to a device without it had
    been answered UNKNOWN_TYPE at every connect, and nothing said what the device ran."""
    s = LinkSession("/dev/robot", configure=Configure(telemetry_period_ms=20, watchdog_ms=300))
    dev = Device()
    no_configure = Hello(PROTOCOL_VERSION, 1, 2, 3, 0x0007, 400, 500)
    actions = s.connected(0.0) + s.on_frame(dev.frame(no_configure), 0.0)
    assert s.state is LinkState.UP
    assert not any(isinstance(m, Configure) for m in sent(actions))
    (report,) = [a for a in actions if isinstance(a, Report)]
    assert report.kind == "configure_unsupported"
    assert "samples every 400 ms with a 500 ms watchdog" in report.detail


# ---------------------------------------------------------------- the Hello shown in status
def test_a_mismatched_hello_is_kept_for_display_not_as_the_devices_hello() -> None:
    """During a version mismatch the status said `firmware None` although the link's reason
    named the firmware: only a compatible Hello was kept. ``seen_hello`` keeps the newest of
    any version for display; ``hello`` stays the compatible device's, for the link's logic."""
    s = LinkSession("/dev/robot")
    assert s.seen_hello is None
    s.connected(0.0)
    other = hello(PROTOCOL_VERSION + 1)
    s.on_frame(Frame(7, other), 0.1)
    assert s.state is LinkState.VERSION_MISMATCH
    assert s.seen_hello == other and s.hello is None
    # Kept after the connection ends, as the last one seen.
    s.disconnected("closed by us", 0.2)
    assert s.seen_hello == other and s.hello is None
    # The right firmware is flashed: both name it.
    s.connected(1.0)
    s.on_frame(Device().frame(hello()), 1.1)
    assert s.up and s.seen_hello == hello() and s.hello == hello()


def test_a_device_reflashed_under_a_compatible_hello_shows_the_new_one() -> None:
    s, dev, _ = up_session()
    dev.seq = 0
    other = Hello(PROTOCOL_VERSION + 1, 2, 0, 0, 0x000F, 20, 300)
    s.on_frame(dev.frame(other), 0.1)
    assert s.state is LinkState.VERSION_MISMATCH
    assert s.seen_hello == other
    assert s.hello == hello()  # the compatible device's, as before


def test_the_newest_hello_of_a_handshake_is_the_one_shown() -> None:
    """A stale boot Hello of the old firmware, then the reply of the right one."""
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    s.on_frame(Frame(0, hello(PROTOCOL_VERSION + 1)), 0.05)
    assert s.seen_hello == hello(PROTOCOL_VERSION + 1)
    s.on_frame(Device(seq=1).frame(hello()), 0.06)
    assert s.up and s.seen_hello == hello()
