"""robotctl step / tune --method relay against a real ``robotd --sim`` (subprocesses,
Zenoh on a free loopback port)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.daemon_harness import Robotd, running_robotd, wait_for

NAME = "tunee2e"


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Robotd]:
    with running_robotd(tmp_path, name=NAME) as robotd:
        yield robotd


def test_step_then_relay_tune_and_apply(daemon: Robotd, tmp_path: Path) -> None:
    step = daemon.ctl("step",
        "left",
        "8",
        "--duration",
        "1.5",
        "--json",
        "--plot",
        str(tmp_path / "step.png"),
    )
    assert step.returncode == 0, step.stderr
    got = json.loads(step.stdout)
    assert got["end"].startswith("tune_done") and got["samples"] >= 12
    r = got["result"]
    assert r["rise_time_s"] is not None and r["rise_time_s"] < 0.5
    assert abs(r["steady_state_error"]) < 0.5
    assert (tmp_path / "step.png").stat().st_size > 10_000

    tune = daemon.ctl("tune", "left", "--method", "relay", "--duration", "5", "--json", "--apply"
    )
    assert tune.returncode == 0, tune.stderr
    got = json.loads(tune.stdout)
    res = got["result"]
    assert res["basis"] == "model"
    # the live loop: telemetry up to 20 ms old adds lag, so K_u is below the 37.5 of the
    # ideal sampled loop; the fitted motor is the simulated one
    assert 15 < res["k_u"] < 40 and 0.25 < res["p_u"] < 0.45
    # (real time, loaded machine: loose bounds around the simulated motor, 0.0911 / 0.07 s)
    assert res["model"]["gain"] == pytest.approx(0.0911, rel=0.25)
    assert res["model"]["time_constant"] == pytest.approx(0.07, rel=0.4)
    applied = got["applied"]["change"]["controller"]["pid_left"]
    assert applied["kp"] == pytest.approx(res["gains"]["tyreus-luyben"]["kp"])
    config = daemon.ctl("gains", "get", "--json")
    assert config.returncode == 0, config.stderr
    shown = json.loads(config.stdout)
    live = shown["left"] if "left" in shown else shown["config"]["controller"]["pid_left"]
    assert live["kp"] == pytest.approx(applied["kp"]) and live["ki"] == pytest.approx(applied["ki"])


def test_refused_experiment_is_exit_1_with_the_reason(daemon: Robotd) -> None:
    # bias 113 (feedforward at 8 rad/s) + 250 is beyond pwm_max
    bad = daemon.ctl("tune", "left", "--method", "relay", "--amplitude", "250")
    assert bad.returncode == 1
    assert "refused" in bad.stderr and "pwm_max" in bad.stderr


def test_a_daemon_that_dies_mid_experiment_is_no_result(daemon: Robotd) -> None:
    """Killed 1 s into a 3 s step: robotctl had analysed the partial trace as if whole (rise
    time, overshoot) and exited 0."""
    step = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "--name", NAME, "--connect", str(daemon.endpoint),
         "step", "left", "8", "--duration", "3", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: daemon.status()["mode"] == "tuning", timeout=20)
        daemon.proc.kill()
        out, err = step.communicate(timeout=60)
    finally:
        step.kill()
    assert step.returncode == 1, out + err
    assert "no end of the experiment" in err and "nothing measured" in err


def _long_step(daemon: Robotd) -> subprocess.Popen[str]:
    """``robotctl step`` of 30 s, once the daemon runs it (mode ``tuning``)."""
    step = subprocess.Popen(
        [sys.executable, "-m", "robotctl", "--name", NAME, "--connect", str(daemon.endpoint),
         "step", "left", "8", "--duration", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: daemon.status()["mode"] == "tuning", timeout=30)
    except BaseException:
        step.kill()
        step.communicate()
        raise
    return step


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_an_experiment_whose_robotctl_is_killed_is_stopped(daemon: Robotd, sig: str) -> None:
    """Only Ctrl-C sent the stop: a `kill` or a dropped ssh session left the experiment
    driving the wheel for its whole duration (up to 60 s)."""
    step = _long_step(daemon)
    try:
        step.send_signal(getattr(signal, sig))
        assert step.wait(timeout=30) == 1
        wait_for(lambda: daemon.status()["mode"] != "tuning", timeout=10)
    finally:
        step.kill()
        step.communicate()


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGSTOP"])
def test_an_experiment_whose_robotctl_goes_silent_is_aborted(daemon: Robotd, sig: str) -> None:
    """A robotctl killed with SIGKILL (no handler runs) or frozen (SIGSTOP: as a network that
    drops without a word) sends no stop: the experiment had run out its whole duration.
    Its keep-alives stop, and the daemon's deadman aborts it."""
    step = _long_step(daemon)
    try:
        step.send_signal(getattr(signal, sig))
        # well within the 30 s it asked for (the deadman is 1 s of the daemon's ticks)
        wait_for(lambda: daemon.status()["mode"] != "tuning", timeout=10)
        assert daemon.status()["mode"] == "stop"  # PWM 0 held, as after any experiment
        wait_for(lambda: "no keep-alive from its client for 1.0 s" in daemon.stderr(),
                 timeout=5)
    finally:
        step.kill()
        step.communicate()
