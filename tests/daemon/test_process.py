"""Process behaviour: signals, systemd notify, --sim, start-up failures, crashes."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from robotd.config import load_settings
from robotd.service import Daemon
from robotd.sim import SimBase
from tests.daemon_harness import wait_for

from .harness import running_daemon
from .helpers import free_port


def _messages(log_dir: Path, topic: str) -> list[bytes]:
    files = sorted(log_dir.glob("*.mcap"))
    assert files, f"no finished MCAP file in {log_dir}: {list(log_dir.iterdir())}"
    out = []
    for path in files:
        with path.open("rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
                assert channel.topic == topic
                out.append(message.data)
    return out


def _assert_zeroed_by_a_command(sim: SimBase) -> None:
    """PWM is 0, and it became 0 when a motor command arrived, not by the firmware watchdog
    (which would be watchdog_ms after the last command, in the simulator's own time)."""
    wait_for(lambda: sim.snapshot().pwm == (0, 0), timeout=2.0)
    when, left, right = sim.pwm_history()[-1]
    assert (left, right) == (0, 0)
    # A command zeroed it (the last one, or one of the final zeros); the watchdog would
    # have done it watchdog_ms (0.3 s) after the last command.
    assert when <= sim.device.last_command_us / 1e6 + 0.002


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_signal_zeroes_motors_closes_logs_exits_0(
    sig: int, sim_base: SimBase, tmp_path: Path
) -> None:
    env = {"WATCHDOG_USEC": "400000"}
    with running_daemon(tmp_path, sim_base.path, name="sig", env=env) as (daemon, client):
        # READY=1 once the loop ticks (the harness waited for it), then WATCHDOG=1 from the
        # ticking loop, and STATUS= once per status period.
        assert "READY=1" in daemon.notices.lines
        daemon.wait_notice("WATCHDOG=1", timeout=10)
        daemon.wait_notice("STATUS=mode", timeout=10)
        client.drive(0.2, 0.0, 0.6)
        assert sim_base.snapshot().pwm != (0, 0)
        rc = daemon.stop(sig)
        assert rc == 0, daemon.stderr()
        _assert_zeroed_by_a_command(sim_base)
        assert "stopping on signal" in daemon.stderr()
        daemon.wait_notice("STOPPING=1", timeout=5)  # said before exiting: already queued
        stopping = daemon.notices.lines.index("STOPPING=1")
        assert not any(line.startswith("READY") for line in daemon.notices.lines[stopping:])

    wheels = [json.loads(m) for m in _messages(daemon.log_dir, "/wheels")]
    assert any(w["left"]["pwm"] > 0 for w in wheels)  # the PWM each tick sent
    motor = [json.loads(m) for m in _messages(daemon.log_dir, "/serial/motor")]
    assert (motor[-1]["left"], motor[-1]["right"]) == (0, 0)  # the stop's zero
    inputs = [json.loads(m) for m in _messages(daemon.log_dir, "/control/input")]
    assert sum(i["motor_seq"] is not None for i in inputs) >= len(inputs) - 1
    frames = [f for i in inputs for f in i["serial"]]  # every telemetry frame, in order
    assert len(frames) >= len(inputs) // 2 and {"seq", "received", "flags"} <= set(frames[0])
    received = [f["received"] for f in frames]
    assert received == sorted(received)
    assert not list(daemon.log_dir.glob("*.active"))  # closed, renamed


def test_sim_flag_runs_its_own_base(tmp_path: Path) -> None:
    with running_daemon(tmp_path, None, name="simbot") as (daemon, client):
        assert "simulated base on" in daemon.stderr()
        x0 = client.rec["odom"].latest()["x"]
        client.drive(0.2, 0.0, 1.0)
        wait_for(lambda: client.rec["odom"].latest()["x"] - x0 > 0.1, timeout=3)
        assert daemon.stop() == 0
    # The banner tells how to drive it, with the exact endpoint.
    err = daemon.stderr()
    assert f"--connect {daemon.endpoint} put -k robot/simbot/cmd_vel" in err
    assert "robotctl --name simbot" in err


def test_listen_port_taken_exits_2_naming_the_likely_twin(tmp_path: Path) -> None:
    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        proc = subprocess.run(
            [sys.executable, "-m", "robotd", "--sim", "--listen", f"tcp/127.0.0.1:{port}",
             "--log-dir", str(tmp_path / "logs")],
            capture_output=True, text=True, timeout=60,
        )
    assert proc.returncode == 2
    assert "cannot open the Zenoh session" in proc.stderr
    assert "a second one named 'bot'?" in proc.stderr
    assert "--listen" in proc.stderr
    # It never started: no `started`, and no `stopping: motors zeroed` (it had said that).
    assert "event stopping" not in proc.stderr and "event started" not in proc.stderr


def test_a_simulated_base_that_cannot_be_made_stops_start_up_naming_the_path(
        tmp_path: Path) -> None:
    """A link path in a missing directory had been a task crash: traceback and exit 1."""
    config = tmp_path / "robotd.toml"
    link = tmp_path / "no-such-dir" / "robot-base"
    config.write_text(f'[simulation]\nlink_path = "{link}"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "robotd", "--sim", "--config", str(config), "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"cannot start the simulated base on {link}: " in proc.stderr
    assert "Traceback" not in proc.stderr


def test_serial_port_missing_keeps_running_link_down(tmp_path: Path) -> None:
    with running_daemon(tmp_path, str(tmp_path / "no-such-tty"), name="nolink",
                        link_up=False) as (d, client):
        assert client.rec["odom"].latest()["mode"] == "link_down"
        status = wait_for(lambda: client.rec["status"].latest())
        assert status["link"]["state"] == "down"
        assert "cannot open" in status["errors"]["link_last_error"]
        assert d.stop() == 0


def test_crash_in_a_task_stops_motors_and_exits_1(sim_base: SimBase, tmp_path: Path) -> None:
    from robotd.core import controller as core

    settings = load_settings(flags={
        ("serial", "port"): sim_base.path, ("log", "enabled"): False, ("name",): "crash",
        ("log", "dir"): str(tmp_path / "logs"),
        ("zenoh", "listen"): [f"tcp/127.0.0.1:{free_port()}"],
    })
    daemon = Daemon(settings, env={})
    real_tick = daemon.controller.tick
    ticks = {"n": 0, "driving_pwm": None}

    def tick(inp: core.TickInput) -> core.TickOutput:
        ticks["n"] += 1
        if ticks["n"] > 25:
            ticks["driving_pwm"] = sim_base.snapshot().pwm
            raise RuntimeError("injected controller bug")
        extra = (core.CmdVel(0.2, 0.0, inp.now),) if inp.link_up else ()
        return real_tick(core.TickInput(inp.now, inp.telemetry, inp.link_up,
                                        inp.commands + extra, inp.params))

    daemon.controller.tick = tick  # type: ignore[method-assign]
    rc = asyncio.run(asyncio.wait_for(daemon.run(), 30))
    assert rc == 1
    assert ticks["driving_pwm"] not in (None, (0, 0))  # it was driving when it crashed
    _assert_zeroed_by_a_command(sim_base)


def test_client_sees_daemon_go_away(sim_base: SimBase, tmp_path: Path) -> None:
    with running_daemon(tmp_path, sim_base.path, name="gone") as (daemon, client):
        wait_for(client.alive, timeout=10)
        t = time.monotonic()
        assert daemon.stop() == 0
        stopping = wait_for(lambda: client.events_since(t, "stopping"), timeout=10)
        assert "motors zeroed" in stopping[0]["text"]
        wait_for(lambda: not client.alive(), timeout=10)  # its liveliness token went with it


def test_journald_lines_have_priority_and_no_timestamp(capsys: pytest.CaptureFixture[str]) -> None:
    import logging

    from robotd.main import setup_logging

    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    try:
        setup_logging("INFO", env={"JOURNAL_STREAM": "8:1234"})
        logging.getLogger("robotd").warning("link lost")
        logging.getLogger("robotd").info("hello")
        setup_logging("INFO", env={})
        logging.getLogger("robotd").info("on a terminal")
    finally:
        root.handlers[:], root.level = saved[0], saved[1]
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "<4>WARNING link lost"
    assert lines[1] == "<6>INFO    hello"
    assert lines[2].endswith("INFO    on a terminal") and lines[2][:4].isdigit()  # timestamp


def test_the_links_own_zero_on_a_loss_is_in_the_log(sim_base: SimBase, tmp_path: Path) -> None:
    """/serial/motor held only the service's zeros: the link's own, on a loss (telemetry
    silent) and at its close, were text in /log only, their seqs in no record."""
    with running_daemon(tmp_path, sim_base.path, name="loss") as (daemon, client):
        client.drive(0.2, 0.0, 0.4)
        start = time.monotonic()
        sim_base.stall_telemetry(True)
        wait_for(lambda: any(not e["data"]["up"] for e in client.events_since(start, "link")),
                 timeout=10)  # the link's own loss, after telemetry_timeout's link_down
        sim_base.stall_telemetry(False)
        assert daemon.stop(signal.SIGTERM) == 0, daemon.stderr()
    motor = [json.loads(m) for m in _messages(daemon.log_dir, "/serial/motor")]
    silent = [m for m in motor if "silent" in (m["why"] or "")]
    assert silent and isinstance(silent[0]["seq"], int), motor
    assert (silent[0]["left"], silent[0]["right"]) == (0, 0)
