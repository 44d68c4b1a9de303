"""Hardware-in-the-loop support: the real robot_base ELF in simavr (firmware/hil/robot_hil).

The harness is driven as a subprocess: its first stdout line is ``PTY <path>``; it reports
``CLIENT open|close t=..``, ``RESET t=..`` and a final ``EXIT ...`` line; the CSV trace
(``--trace``) holds the pin-level PWM, the model's wheel speeds and encoder counts over
simulated time. All timing assertions use simulated time (trace rows, MCU timestamps).

Skipped only when the AVR toolchain or libsimavr is missing *and* ``CI`` is not set; in CI a
missing toolchain fails the stage.
"""

from __future__ import annotations

import csv
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import serial

from robotd.protocol import Decoder, Frame, Message, Telemetry, encode

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
HARNESS = FIRMWARE / "hil" / "build" / "robot_hil"
ROBOT_BASE_ELF = FIRMWARE / "build" / "robot_base.elf"


def toolchain_problem() -> str | None:
    missing = [tool for tool in ("avr-gcc", "avr-g++", "make", "cc") if shutil.which(tool) is None]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("libsimavr-dev (/usr/include/simavr)")
    if not Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino").is_dir():
        missing.append("arduino-core-avr")
    return ", ".join(missing) or None


@dataclass
class TraceRow:
    time_s: float
    pwm: dict[int, float]  # duty 0..1 per Arduino pin, from the timer registers
    pin_level: dict[int, float]  # duty measured from the pin's level over the row's window
    count_left: int
    count_right: int
    wheel_speed_left: float
    wheel_speed_right: float
    rx_bytes: int
    client: bool
    resets: int

    @property
    def all_pwm_zero(self) -> bool:
        return all(d == 0.0 for d in self.pwm.values())


def read_trace(path: Path) -> list[TraceRow]:
    rows = []
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            try:
                rows.append(_row(r))
            except (TypeError, ValueError):  # a partly written last line
                continue
    return rows


def _row(r: dict[str, str]) -> TraceRow:
    return TraceRow(
        time_s=float(r["time_s"]),
        pwm={p: float(r[f"pwm{p}"]) for p in (5, 6, 10, 11)},
        pin_level={p: float(r[f"pin{p}"]) for p in (5, 6, 10, 11)},
        count_left=int(r["count_left"]),
        count_right=int(r["count_right"]),
        wheel_speed_left=float(r["wheel_speed_left"]),
        wheel_speed_right=float(r["wheel_speed_right"]),
        rx_bytes=int(r["rx_bytes"]),
        client=r["client"] == "1",
        resets=int(r["resets"]),
    )


@dataclass
class Harness:
    """One robot_hil process running robot_base."""

    proc: subprocess.Popen[str]
    pty: str
    trace_path: Path
    lines: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._reader.start()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def events(self) -> list[str]:
        """stdout lines the harness printed so far."""
        return list(self.lines)

    def reset_times(self) -> list[float]:
        return [float(e.split("t=")[1]) for e in self.events() if e.startswith("RESET ")]

    def trace(self) -> list[TraceRow]:
        return read_trace(self.trace_path)

    def stop(self) -> str:
        """Stop the harness; returns its EXIT line."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)
        exits = [e for e in self.events() if e.startswith("EXIT ")]
        return exits[-1] if exits else ""


class Client:
    """A host speaking robotd.protocol to the firmware over the harness's pty."""

    def __init__(self, port: str) -> None:
        self.port = serial.Serial(port, 115200, timeout=0.01)
        self.decoder = Decoder()
        self.frames: list[Frame] = []
        self.seq = 0
        self.bytes_sent = 0  # to find a frame's arrival in the trace's rx_bytes column

    def send(self, message: Message) -> int:
        seq = self.seq
        self.send_raw(encode(message, seq))
        return seq

    def send_raw(self, wire: bytes) -> None:
        """Bytes as they are (a frame from encode_raw, noise); they take the next seq."""
        self.port.write(wire)
        self.bytes_sent += len(wire)
        self.seq = (self.seq + 1) % 256

    def poll(self) -> list[Frame]:
        new = self.decoder.feed(self.port.read(4096))
        self.frames.extend(new)
        return new

    def wait_for(self, kind: type, *, after: int = 0, timeout: float = 30.0) -> Frame:
        """The first frame of ``kind`` at index >= ``after`` (wall timeout is only a guard)."""
        deadline = time.monotonic() + timeout
        while True:
            for f in self.frames[after:]:
                if isinstance(f.message, kind):
                    return f
            if time.monotonic() > deadline:
                raise AssertionError(f"no {kind.__name__} within {timeout} s wall")
            self.poll()

    def telemetry(self) -> list[Telemetry]:
        return [f.message for f in self.frames if isinstance(f.message, Telemetry)]

    def run_until_mcu(self, seconds: float, *, every: Message | None = None,
                      period: float = 0.05, timeout: float = 60.0) -> Telemetry:
        """Read until telemetry's MCU clock passes ``seconds``; optionally resend ``every``
        each ``period`` s of MCU time (a host keeping the watchdog fed)."""
        deadline = time.monotonic() + timeout
        next_send = None
        while True:
            self.poll()
            tel = self.telemetry()
            now = tel[-1].mcu_us / 1e6 if tel else 0.0
            if every is not None and (next_send is None or now >= next_send):
                self.send(every)
                next_send = now + period
            if now >= seconds:
                return tel[-1]
            if time.monotonic() > deadline:
                raise AssertionError(f"MCU clock stuck at {now} s, wanted {seconds} s")

    def close(self) -> None:
        self.port.close()


