"""robotctl step / tune: usage errors, the sim check, an unreachable daemon."""

from __future__ import annotations

import pytest

from robotctl.cli import main
from robotctl.tune_experiment import is_simulated


@pytest.mark.parametrize(
    "argv",
    [
        ["step", "middle", "8"],
        ["step", "left", "0"],
        ["step", "left", "nan"],
        ["step", "left", "8", "--duration", "-1"],
        ["step", "left", "8", "--amplitude", "300"],
        ["step", "left", "8", "--plot", "/no/such/dir/x.png"],
        ["step", "left", "8", "--plot", "step.txt"],  # had failed after the experiment
        ["tune", "left", "--method", "chirp"],
        ["tune", "left", "--rule", "cohen-coon"],
        ["tune", "left", "--hysteresis", "-0.1"],
        ["tune", "left", "--kp-factor", "1.0"],
    ],
)
def test_wrong_usage_exits_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        code = main(["--connect", "tcp/127.0.0.1:9", *argv])
        raise SystemExit(code)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_unreachable_daemon_exits_1(free_port: int, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--connect", f"tcp/127.0.0.1:{free_port}", "step", "left", "8"]) == 1
    assert "robotctl:" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("status", "sim"),
    [
        ({"sim": True}, True),
        # the daemon says it: a port or a firmware naming "sim" is no simulator
        ({"sim": False, "link": {"port": "/dev/serial/by-id/usb-SimpleRobotics_Uno-if00"}},
         False),
        ({"firmware": "1.0.0-sim"}, False),
        ({"firmware": "1.0.0", "link": {"port": "/dev/ttyACM0"}}, False),
        ({"sim": "yes", "link": "garbage"}, False),
        ({}, False),
    ],
)
def test_is_simulated(status: dict[str, object], sim: bool) -> None:
    assert is_simulated(status) is sim
