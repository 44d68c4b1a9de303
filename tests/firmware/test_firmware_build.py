"""The firmware builds for the Uno, fits with margin, and its protocol code passes the vectors."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.conftest import unavailable

pytestmark = pytest.mark.timeout(600)  # full AVR builds, each make given up to 300 s

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
FLASH_MAX = 32256  # ATmega328P 32 KiB minus the Optiboot bootloader
RAM_MAX = 2048
AVR_TOOLS = ("make", "avr-gcc", "avr-g++", "avr-objcopy", "avr-size")
HOST_TOOLS = ("make", "gcc", "g++")
ARDUINO_CORE = Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h")


def _require(tools: tuple[str, ...], files: tuple[Path, ...] = ()) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    missing += [str(f) for f in files if not f.exists()]
    if not missing:
        return
    unavailable(f"firmware toolchain missing: {', '.join(missing)}",
                "apt install gcc-avr avr-libc arduino-core-avr g++")


def _make(build_dir: Path, *targets: str) -> str:
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE), f"BUILD={build_dir}", *targets],
        capture_output=True,
        text=True,
        timeout=300,
    )
    command = " ".join(["make", *targets])
    assert result.returncode == 0, f"{command} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


def test_firmware_builds_and_fits_the_uno(tmp_path: Path) -> None:
    _require(AVR_TOOLS, (ARDUINO_CORE,))
    out = _make(tmp_path / "build")
    assert (tmp_path / "build" / "robot_base.elf").stat().st_size > 0
    hex_lines = (tmp_path / "build" / "robot_base.hex").read_text().splitlines()
    assert hex_lines[0].startswith(":") and hex_lines[-1] == ":00000001FF"  # Intel HEX EOF record
    flash = int(re.search(r"^flash: (\d+) bytes", out, re.M).group(1))  # type: ignore[union-attr]
    ram = int(re.search(r"^ram: (\d+) bytes", out, re.M).group(1))  # type: ignore[union-attr]
    assert 1000 < flash < 0.5 * FLASH_MAX, f"flash {flash} B"
    # Static RAM only: leave at least half of the 2 KiB for the stack.
    assert 100 < ram < 0.5 * RAM_MAX, f"ram {ram} B"


def test_firmware_protocol_passes_vectors_on_host(tmp_path: Path) -> None:
    _require(HOST_TOOLS)
    out = _make(tmp_path / "build", "host-test")
    results = re.findall(r"host-test: (\d+) checks, (\d+) failures", out)
    assert len(results) == 2, out  # built as C and as C++
    for checks, failures in results:
        assert int(failures) == 0 and int(checks) > 100


def test_firmware_clean_removes_build(tmp_path: Path) -> None:
    _require(HOST_TOOLS)
    build = tmp_path / "build"
    _make(build, "host-test")
    assert build.exists()
    _make(build, "clean")
    assert not build.exists()


def test_missing_toolchain_skips_locally_but_fails_in_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="avr-gcc"):
        _require(AVR_TOOLS)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI is set"):
        _require(AVR_TOOLS)
