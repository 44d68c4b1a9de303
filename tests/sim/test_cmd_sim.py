"""``robotctl sim``: starts a base by hand, prints its path, stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from robotctl.cli import main
from robotd.protocol import Decoder, Telemetry


def test_robotctl_sim_runs_until_ctrl_c(tmp_path: Path) -> None:
    link = tmp_path / "robot-base"
    proc = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "sim", "--link", str(link), "--corrupt", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.startswith("simulated base on /dev/pts/")
        assert f"symlink {link} -> " in proc.stdout.readline()
        assert os.path.islink(link)
        with serial.Serial(str(link), 115200, timeout=0) as port:
            dec = Decoder()
            frames = []
            deadline = time.monotonic() + 10

            def telemetry() -> int:  # the boot Hello may be among the first frames
                return sum(isinstance(f.message, Telemetry) for f in frames)

            while time.monotonic() < deadline and telemetry() < 5:
                frames += dec.feed(port.read(4096))
                time.sleep(0.02)
            assert telemetry() >= 5
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
        assert not os.path.lexists(link)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "--corrupt", "2"],
        ["sim", "--radius", "nan"],
        ["sim", "--deadband", "300"],
        ["sim", "--protocol-version", "999"],
    ],
)
def test_robotctl_sim_wrong_usage_exits_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    assert code == 2
    assert "error" in capsys.readouterr().err
