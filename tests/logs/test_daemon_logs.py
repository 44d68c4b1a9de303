"""The logs of a real `robotd --sim` run: complete, every rotated file recomputable on its own,
and salvaged after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.conftest import pick_free_port

TOPICS = {
    "/odom",
    "/wheels",
    "/status",
    "/events",
    "/tf",
    "/log",
    "/control/input",
    "/sim/truth",  # a --sim run
    "/control/state",
}
NOT_LOGGED = {"/pose", "/control/output", "/serial/telemetry", "/cmd_vel"}
"""Repeats of other topics (``/tf``; ``/odom`` + ``/wheels``; ``/control/input.serial``;
``/control/input.commands``).
``/serial/motor`` is only the zero PWM of a stop (per tick: ``/control/input.motor_seq``)."""


def start_daemon(log_dir: Path, endpoint: str, *options: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "robotd", "--sim", "--listen", endpoint, "--log-dir", str(log_dir),
         *options],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def robotctl(endpoint: str, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robotctl", "--connect", endpoint, *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )


def wait_up(proc: subprocess.Popen[str], endpoint: str) -> None:
    deadline = time.monotonic() + 20
    while robotctl(endpoint, "status").returncode != 0:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert time.monotonic() < deadline, "robotd --sim did not come up"
        time.sleep(0.2)


def read(path: Path) -> tuple[dict[str, int], list[int]]:
    counts: dict[str, int] = {}
    times: list[int] = []
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # indexed: it has a summary section
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            times.append(message.log_time)
    return counts, times


def test_a_clean_run_is_complete_and_recomputes_exactly(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    proc = start_daemon(tmp_path, endpoint)
    try:
        wait_up(proc, endpoint)
        assert robotctl(endpoint, "cmd-vel", "0.2", "0.8", "--duration", "2").returncode == 0
        assert robotctl(endpoint, "gains", "set", "both", "kp=7").returncode == 0
        assert robotctl(endpoint, "stop").returncode == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    files = sorted(tmp_path.glob("robotd-*.mcap"))
    assert len(files) == 1 and not list(tmp_path.glob("*.active"))
    counts, times = read(files[0])
    assert set(counts) >= TOPICS, TOPICS - set(counts)
    assert not set(counts) & NOT_LOGGED
    assert counts["/control/input"] >= 20 and all(t > 0 for t in times)
    assert counts["/odom"] == counts["/wheels"] == counts["/tf"] == counts["/control/input"]
    assert counts["/sim/truth"] == counts["/odom"]  # one true pose per tick
    info = robotctl(endpoint, "info", str(files[0]), "--json")
    assert info.returncode == 0, info.stderr
    done = robotctl(endpoint, "recompute", str(files[0]), "--json")
    assert done.returncode == 0, done.stdout + done.stderr
    (report,) = json.loads(done.stdout)["files"]
    assert report["ok"] is True and report["first_tick"] == 1
    assert report["ticks"] == counts["/control/input"]
    assert report["compared"]["/odom"] == report["compared"]["/wheels"] == report["ticks"]
    png = tmp_path / "run.png"
    assert robotctl(endpoint, "plot", str(files[0]), "-o", str(png)).returncode == 0
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("flush_s", [1.0])
def test_sigkill_then_restart_salvages_all_but_the_last_second(
    tmp_path: Path, flush_s: float
) -> None:
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    proc = start_daemon(tmp_path, endpoint)
    try:
        wait_up(proc, endpoint)
        assert robotctl(endpoint, "cmd-vel", "0.2", "0", "--duration", "2.5").returncode == 0
        killed_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    leftovers = list(tmp_path.glob("*.mcap.active"))
    assert len(leftovers) == 1

    second = start_daemon(tmp_path, endpoint)
    try:
        wait_up(second, endpoint)
        status = json.loads(robotctl(endpoint, "status", "--json").stdout)["status"]
        assert status["log"]["state"] == "ok"  # logging goes on after the salvage
    finally:
        second.send_signal(signal.SIGTERM)
        assert second.wait(timeout=20) == 0
        stderr = second.stderr.read() if second.stderr else ""
    assert not list(tmp_path.glob("*.active"))
    files = sorted(tmp_path.glob("robotd-*.mcap"))
    assert len(files) == 2  # the salvaged run and the restart's own file
    salvaged = min(files, key=lambda p: p.stat().st_mtime)
    counts, times = read(salvaged)
    assert counts.get("/control/input", 0) >= 20
    assert {"/odom", "/wheels", "/control/input"} <= set(counts)
    lost_s = (killed_ns - max(times)) / 1e9
    assert lost_s < flush_s + 1.0, f"salvage lost {lost_s:.2f} s"  # flush period + slack
    assert "salvaged" in stderr, stderr[-2000:]
    # the salvaged file begins with its state, so it recomputes (its last tick may be cut)
    done = robotctl(endpoint, "recompute", str(salvaged), "--json")
    assert done.returncode == 0, done.stdout + done.stderr
    (report,) = json.loads(done.stdout)["files"]
    assert report["first_tick"] == 1 and report["ticks"] >= counts["/control/input"] - 1


def first_topic(path: Path) -> str:
    with path.open("rb") as f:
        _schema, channel, _message = next(make_reader(f).iter_messages())
    return channel.topic


def test_every_file_of_a_rotated_run_recomputes_on_its_own(tmp_path: Path) -> None:
    config = tmp_path / "robotd.toml"
    config.write_text("[log]\nrotate_seconds = 5\n")
    logs = tmp_path / "logs"
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    proc = start_daemon(logs, endpoint, "--config", str(config))
    try:
        wait_up(proc, endpoint)
        deadline = time.monotonic() + 90
        turn = 0
        while len(list(logs.glob("robotd-*.mcap"))) < 2:  # two finished, the third open
            assert time.monotonic() < deadline, "no rotation within 90 s"
            turn += 1
            assert robotctl(endpoint, "cmd-vel", "0.2", "0.8" if turn % 2 else "-0.5",
                            "--duration", "1").returncode == 0
            if turn == 3:  # a gain change inside the run goes through the state too
                assert robotctl(endpoint, "gains", "set", "both", "kp=7").returncode == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    files = sorted(logs.glob("robotd-*.mcap"), key=lambda p: p.stat().st_mtime_ns)
    assert len(files) >= 3 and not list(logs.glob("*.active"))
    assert [first_topic(f) for f in files] == ["/control/state"] * len(files)
    reports = []
    for f in files[1:3]:  # the 2nd and the 3rd file, each on its own
        done = robotctl(endpoint, "recompute", str(f), "--json")
        assert done.returncode == 0, done.stdout + done.stderr
        (report,) = json.loads(done.stdout)["files"]
        assert report["ok"] is True and report["ticks"] > 0
        reports.append(report)
    # the 3rd file starts at the tick after the 2nd one's last: no tick lost in between
    assert reports[1]["first_tick"] == reports[0]["last_tick"] + 1


def _drive_and_read_status(endpoint: str) -> tuple[float, dict]:
    x0 = json.loads(robotctl(endpoint, "echo", "odom", "--json", "--count", "1").stdout)["x"]
    assert robotctl(endpoint, "cmd-vel", "0.2", "0", "--duration", "2").returncode == 0
    x1 = json.loads(robotctl(endpoint, "echo", "odom", "--json", "--count", "1").stdout)["x"]
    status = json.loads(robotctl(endpoint, "status", "--json").stdout)["status"]
    return x1 - x0, status


def test_an_unwritable_log_directory_does_not_stop_control(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "logs"
    not_a_dir.write_text("a file where the log directory should be")
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    proc = start_daemon(not_a_dir, endpoint)
    try:
        wait_up(proc, endpoint)
        moved, status = _drive_and_read_status(endpoint)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    assert moved > 0.2
    assert status["log"]["state"] == "off" and status["log"]["error"]


def test_a_full_disk_turns_logging_off_and_control_goes_on(tmp_path: Path) -> None:
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)], capture_output=True
        ).returncode
        != 0
    ):
        if os.environ.get("CI"):
            pytest.fail("CI runs as root and must be able to mount a tmpfs")
        pytest.skip("cannot mount a tmpfs here (not root?)")
    endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
    try:
        proc = start_daemon(mnt, endpoint)
        try:
            wait_up(proc, endpoint)
            deadline = time.monotonic() + 60
            while True:  # ~30 kB/s of logs: the 96 kB disk fills within seconds
                moved, status = _drive_and_read_status(endpoint)
                if status["log"]["state"] == "off" or time.monotonic() > deadline:
                    break
            moved, status = _drive_and_read_status(endpoint)
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=20) == 0
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
    assert status["log"]["state"] == "off", status["log"]
    error = status["log"]["error"] or ""  # at start: less than [log] min_free_bytes free
    assert "No space" in error or "ENOSPC" in error or "disk almost full" in error
    assert moved > 0.2  # driving after the disk filled up
    assert status["mode"] in ("idle", "velocity")
