"""Device reboots across a reconnect (an Uno resets when its port is opened): the first sample
of a connection is checked against the clock predicted from the last one, and a boot Hello in a
reconnect's handshake counts. A device that kept running is not called rebooted."""

from __future__ import annotations

import pytest

from robotd.protocol import PROTOCOL_VERSION, HelloRequest, LinkSession, LinkState
from robotd.protocol.actions import Action, Rebooted
from robotd.protocol.reboots import RebootWatch

from .test_session import BOOTED, CFG, Device, deliver, hello, kinds, of, sent, tel, up_session

WRAP = 0x1_0000_0000
# Uptimes (min) of the device before the reconnect: below and above 2^31 us (35.8 min), and
# just before the clock wraps (71.6 min), where the rebooted clock is *ahead* of the old one.
UPTIMES_MIN = [0.1, 33.0, 40.0, 66.7, 71.5]


def _reconnect(
    s: LinkSession, dev: Device, uptime_min: float, *, boot_hello: bool
) -> list[Action]:
    """Up, one sample at `uptime_min`, the cable jiggled, the port opened again at 1.0 s: the
    reconnect's actions."""
    deliver(s, dev, tel(round(uptime_min * 60e6) % WRAP, counts=50_000), 0.1)
    actions = s.disconnected("device vanished", 0.2) + s.connected(1.0)
    if boot_hello:  # the Uno's reset on open, announced
        actions += s.on_frame(dev.boot(), 1.1)
        actions += s.on_timer(1.6)  # the confirmation's wait (nothing answered it)
    else:  # its boot Hello was lost: only the reply to our HelloRequest (seq 1)
        dev.seq = 1
        actions += s.on_frame(dev.frame(hello()), 1.6)
    assert s.state is LinkState.UP
    return actions


@pytest.mark.parametrize("uptime_min", UPTIMES_MIN)
@pytest.mark.parametrize("boot_hello", [True, False], ids=["boot-hello", "hello-lost"])
def test_a_reboot_across_a_reconnect_is_seen_whatever_the_old_uptime(
    uptime_min: float, boot_hello: bool
) -> None:
    s, dev, _ = up_session(configure=CFG)
    actions = _reconnect(s, dev, uptime_min, boot_hello=boot_hello)
    # The Uno's clock restarted near 1 s (its bootloader), its counts at 0.
    sample, more = deliver(s, dev, tel(1_300_000, counts=0), 1.75)
    actions += more
    assert sample.rebooted and sample.epoch == 1
    assert kinds(actions) == ["device_rebooted"]  # once, however many signs
    why = of(actions, Rebooted)
    assert s.counters.device_reboots == 1
    if not boot_hello:
        assert why[0].why.startswith("device clock 1300000 us, expected ~")
        assert "after 1.65 s" in why[0].why
    second, _ = deliver(s, dev, tel(1_320_000, counts=3), 1.77)
    assert not second.rebooted and second.epoch == 1


# (old mcu_us, host seconds between the two samples, device clock rate vs the host's)
KEPT_RUNNING = [
    (9_000_000, 1.6, 1.0),
    (2_400_000_000, 1.6, 1.0),  # above 2^31: the int32 difference from the old clock is negative
    (4_000_000_000, 1.6, 0.995),  # wraps during the outage, a slow resonator
    (4_294_000_000, 3.0, 1.005),
    (2_000_000_000, 600.0, 1.01),  # 10 min out, 1 % fast: 6 s off, inside 2 s + 2 %
    (2_000_000_000, 600.0, 0.99),
    (0x9000_0000, 2400.0, 1.0),  # 40 min out: past half the wrap, the prediction still holds
    (123_456_789, 2400.0, 1.015),
    (5_000_000, 200_000.0, 1.0),  # 2.3 days: the tolerance covers the whole clock, no verdict
]


@pytest.mark.parametrize(("old_us", "elapsed", "rate"), KEPT_RUNNING)
def test_a_device_that_kept_running_across_a_reconnect_is_no_reboot(
    old_us: int, elapsed: float, rate: float
) -> None:
    s, dev, _ = up_session()
    deliver(s, dev, tel(old_us, counts=50_000), 0.1)
    s.disconnected("device vanished", 0.2)
    s.connected(0.1 + elapsed - 0.3)
    s.on_frame(dev.frame(hello()), 0.1 + elapsed - 0.2)  # a reply: the seq ran on, no boot
    new_us = (old_us + round(elapsed * 1e6 * rate) - 30_000) % WRAP  # sampled 30 ms ago
    sample, actions = deliver(s, dev, tel(new_us, counts=50_100), 0.1 + elapsed)
    assert not sample.rebooted and sample.epoch == 0
    assert not kinds(actions) and s.counters.device_reboots == 0


def test_the_tolerance_is_two_seconds_and_two_percent_of_the_outage() -> None:
    def verdict(new_us: int, now: float) -> str | None:
        w = RebootWatch()
        w.sample(1, tel(2_500_000_000), 10.0)
        w.new_connection()
        return w.check(tel(new_us % WRAP), now)

    expected = 2_500_000_000 + 100_000_000  # 100 s later: tolerance 2 s + 2 s
    assert verdict(expected + 3_990_000, 110.0) is None
    assert verdict(expected - 3_990_000, 110.0) is None
    assert verdict(expected + 4_010_000, 110.0) is not None  # ahead: also not this clock
    why = verdict(expected - 4_010_000, 110.0)
    assert why == "device clock 2595990000 us, expected ~2600000000 after 100.00 s"


def test_within_a_connection_only_the_clock_going_back_counts() -> None:
    """A host stall reads buffered frames late: a prediction from arrival times would be
    wrong, so within a connection the rule stays "the clock went back"."""
    s, dev, _ = up_session()
    deliver(s, dev, tel(10_000_000), 0.1)
    sample, actions = deliver(s, dev, tel(10_020_000), 30.0)  # read 30 s late
    assert not sample.rebooted and not kinds(actions)


def test_a_boot_hello_on_the_first_connection_is_no_reboot() -> None:
    """Nothing delivered yet: no counts to re-baseline."""
    s = LinkSession("/dev/robot")
    dev = Device()
    s.connected(0.0)
    s.on_frame(dev.boot(), 0.1)
    s.on_frame(dev.frame(hello()), 0.15)
    sample, _ = deliver(s, dev, tel(200_000, flags=BOOTED), 0.2)
    assert s.up and not sample.rebooted and sample.epoch == 0
    assert s.counters.device_reboots == 0


def test_a_boot_hello_in_a_reconnects_handshake_is_a_reboot_when_the_clock_cannot_tell() -> None:
    """After 2.3 days away the clock proves nothing; the boot Hello was sent after the last
    sample delivered (the old connection read every byte before it), so it is a reboot."""
    s, dev, _ = up_session(configure=CFG)
    deliver(s, dev, tel(5_000_000, counts=50_000), 0.1)
    s.disconnected("device vanished", 0.2)
    s.connected(200_000.0)
    actions = s.on_frame(dev.boot(), 200_000.1)
    assert kinds(actions) == ["device_rebooted"]
    assert of(actions, Rebooted) == [Rebooted("boot Hello on reconnecting", 1)]
    assert sent(actions) == [HelloRequest(PROTOCOL_VERSION)]  # the stale check, as before
    reply = s.on_frame(dev.frame(hello()), 200_000.15)
    assert s.up and "device_rebooted" not in kinds(reply)
    sample, actions = deliver(s, dev, tel(150_000, flags=BOOTED), 200_000.2)
    assert sample.rebooted and sample.epoch == 1 and not kinds(actions)
    assert s.counters.device_reboots == 1


def test_a_reboot_seen_in_a_failed_handshake_still_flags_the_next_connections_sample() -> None:
    s, dev, _ = up_session()
    deliver(s, dev, tel(2_400_000_000, counts=50_000), 0.1)
    s.disconnected("device vanished", 0.2)
    s.connected(1.0)
    s.on_frame(dev.boot(), 1.1)
    s.disconnected("device vanished", 1.2)  # gone again before the handshake ended
    s.connected(2.0)
    s.on_frame(dev.boot(), 2.1)  # reset again by this open: the same re-baseline
    s.on_timer(2.6)
    sample, _ = deliver(s, dev, tel(700_000), 2.7)
    assert s.up and sample.rebooted and sample.epoch == 1
    assert s.counters.device_reboots == 1
