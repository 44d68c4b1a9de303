"""The serial line's rate in real time (11.52 bytes a ms at 115200 baud) and the floor of
``[serial] batch_lead_ms`` it sets. Sim-clock orderings, never wall-clock timings."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import serial

from robotd.link_sections import SerialSettings
from robotd.protocol import (
    MAX_BATCH,
    Decoder,
    Hello,
    HelloRequest,
    MotorCommand,
    TelemetryBatch,
    encode,
)
from robotd.protocol.messages import BAUD
from robotd.sim import SimBase
from robotd.sim.line import Line, wire_us

HIL_COMMAND_LATENCY_MS = 3.5  # tick to the MotorCommand's last byte at the device (link.md)


def _largest_batch() -> bytes:
    samples = [(1000 * k, 30000 + k, -30000 - k, (7, 255, -255)) for k in range(MAX_BATCH)]
    return encode(TelemetryBatch.from_samples(samples, 0xFFFF, 255, 255, -255), 255)


def test_the_line_releases_bytes_at_its_rate() -> None:
    line = Line(115200)
    frame = _largest_batch()
    line.put(frame, 1000.0)
    assert line.take(1000.0) == b""
    assert line.next_due_us() == pytest.approx(1000 + wire_us(len(frame)))
    assert len(line.take(1000 + wire_us(10))) == 10
    line.put(b"\x01\x02\x00", 1500.0)  # written while the line is busy: it waits its turn
    assert line.take(1000 + wire_us(len(frame)) - 1) == frame[10:-1]
    assert line.take(1000 + wire_us(len(frame))) == frame[-1:]
    assert line.take(1000 + wire_us(len(frame) + 2)) == b"\x01\x02"
    assert line.through_us() == pytest.approx(1000 + wire_us(len(frame) + 2))
    assert line.take(1e6) == b"\x00" and line.next_due_us() is None
    line.put(b"x", 1e6)  # an idle line starts a byte when it is written
    assert line.take(1e6 + wire_us(1) - 1) == b"" and line.take(1e6 + wire_us(1)) == b"x"
    full = Line(115200, capacity=4)
    full.put(b"abcdef", 0.0)
    assert full.lost == 2 and len(full) == 4


def test_frames_go_to_the_host_whole() -> None:
    """Byte by byte, a client opening the pty and flushing its input got a frame's tail."""
    line = Line(115200, whole_frames=True)
    line.put(b"ab\x00cd\x00", 0.0)
    assert line.take(wire_us(2)) == b""
    assert line.take(wire_us(5)) == b"ab\x00"
    assert line.take(wire_us(6)) == b"cd\x00"
    line.put(b"no delimiter", 1e6)  # (a fault ate it): whole once all of it is through
    assert line.take(1e6 + wire_us(11)) == b"" and line.take(1e6 + wire_us(12))


def test_the_real_time_base_paces_both_directions(tmp_path: Path) -> None:
    """The sim had written every byte at once: its frames reached the host 6-7 ms before the
    firmware's. At 9600 baud the wire's times are long enough to see on the sim's clock."""
    baud = 9600
    sim = SimBase(link_path=tmp_path / "robot-base", baud=baud).start()
    received_us: list[int] = []
    real_receive = sim.device.receive

    def receive(data: bytes) -> None:
        received_us.append(sim.device.sim_us)
        real_receive(data)

    sim.device.receive = receive  # type: ignore[method-assign]
    request = encode(HelloRequest(), 0)
    try:
        with serial.Serial(sim.path, baud, timeout=0) as port:
            dec = Decoder()
            deadline = time.monotonic() + 10
            while not any(isinstance(f.message, Hello) for f in dec.feed(port.read(4096))):
                assert time.monotonic() < deadline, "no boot Hello"
                time.sleep(0.005)
            written_us = sim.snapshot().mcu_us
            port.write(request)
            hellos: list[Hello] = []
            while not hellos:
                assert time.monotonic() < deadline, "no Hello in reply"
                hellos = [f.message for f in dec.feed(port.read(4096))
                          if isinstance(f.message, Hello)]
                time.sleep(0.002)
            answered_us = sim.snapshot().mcu_us
    finally:
        sim.close()
    assert received_us, "the device got nothing"
    reply = encode(hellos[0], 0)
    # The request reached the device when its last bit was through, the reply the host when
    # its own was (sim clock, µs; the clocks are one: nothing rebooted).
    assert received_us[0] - written_us >= math.floor(wire_us(len(request), baud))
    assert answered_us - received_us[0] >= math.floor(wire_us(len(reply), baud))


def test_the_virtual_clock_is_not_paced(tmp_path: Path) -> None:
    with SimBase(link_path=tmp_path / "rb", realtime=False, baud=300) as sim:
        assert sim.advance(0.0)  # the boot Hello and first Telemetry, at once
        assert sim.advance(0.02)  # the next Telemetry, not 1 s later


def test_the_batch_lead_floor_is_what_the_wire_needs() -> None:
    """1 ms had been accepted: every tick then ran on the previous period's samples."""
    frame, command = len(_largest_batch()), len(encode(MotorCommand(-32768, 32767), 255))
    assert (frame, command) == (68, 10)
    floor = math.ceil(wire_us(frame, BAUD) / 1000 + HIL_COMMAND_LATENCY_MS)
    assert floor == 10
    assert SerialSettings.model_fields["batch_lead_ms"].metadata[0].ge == floor
    with pytest.raises(ValueError, match="batch_lead_ms"):
        SerialSettings(batch_lead_ms=floor - 1)
    assert SerialSettings(batch_lead_ms=floor).batch_lead_ms == floor


def test_a_flood_of_host_bytes_waits_in_the_pty(tmp_path: Path) -> None:
    """At the line's rate the host's bytes would pile up without end: they wait in the pty,
    as a UART driver holds them, and none is lost."""
    sim = SimBase(link_path=tmp_path / "robot-base").start()
    try:
        with serial.Serial(sim.path, 115200, timeout=0) as port:
            sent = 3000  # 30 kB: 2.6 s of line, more than the pty holds
            port.write(encode(MotorCommand(10, 10), 1) * sent)  # blocks while the pty is full
            assert len(sim._to_device_line) <= 256 + 4096
            deadline = time.monotonic() + 30
            while sim.counters().motor_commands < sent:
                assert time.monotonic() < deadline, f"{sim.counters().motor_commands} of {sent}"
                port.read(65536)
                time.sleep(0.01)
            assert sim.counters().bad_frames_rx == 0
    finally:
        sim.close()
