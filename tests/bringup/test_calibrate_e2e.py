"""robotctl calibrate against a real robotd --sim whose left wheel is 1 % larger and whose
track is 3 % wider than configured: two passes of --truth --apply take the UMBmark error to
under a tenth. Bad measurements and arguments are refused before anything moves."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from tests.bringup.live import robotctl, robotd

WRONG = "[simulation]\nradius_left = 0.03333\ntrack = 0.1648\n"
SIZE = ("--size", "0.5")


@pytest.mark.slow
def test_two_passes_take_the_umbmark_error_below_a_tenth(tmp_path: Path) -> None:
    toml = tmp_path / "robotd.toml"
    toml.write_text("# my robot\n[controller.geometry]\nradius = 0.033  # measured\n")
    with robotd(tmp_path, WRONG) as endpoint:
        first = robotctl(endpoint, "calibrate", *SIZE, "--truth", "--apply", "--json",
                         timeout=300)
        assert first.returncode == 0, first.stderr
        second = robotctl(endpoint, "calibrate", *SIZE, "--truth", "--apply", "--verify",
                          "--json", "--write", str(toml), "--plot", str(tmp_path / "u.png"),
                          timeout=400)
        assert second.returncode == 0, second.stderr
    one, two = json.loads(first.stdout), json.loads(second.stdout)
    before, after = one["e_max"], two["after"]["e_max"]
    assert before > 0.05  # the faults are really there: centimetres on a 0.5 m square
    assert after <= before / 10, (before, two["e_max"], after)
    corrected = two["corrected"]
    true_left, true_right = 0.03333, 0.033
    assert corrected["radius"] * corrected["radius_factor_left"] == pytest.approx(
        true_left, rel=2e-3)
    assert corrected["radius"] * corrected["radius_factor_right"] == pytest.approx(
        true_right, rel=2e-3)
    assert corrected["track"] == pytest.approx(0.1648, rel=5e-3)
    written = tomllib.loads(toml.read_text())["controller"]["geometry"]
    assert written == pytest.approx(corrected)
    assert toml.read_text().startswith("# my robot\n")
    assert (tmp_path / "u.png").stat().st_size > 10_000


def test_typed_errors_compute_without_driving(tmp_path: Path) -> None:
    with robotd(tmp_path, "") as endpoint:
        good = robotctl(endpoint, "calibrate", "--measured=-0.02,-0.02,0.1,-0.1",
                        "--straight-measured", "1.01", "--json")
        bad = robotctl(endpoint, "calibrate", "--measured=-0.4,-0.4,0.4,-0.4", "--size",
                       "0.3")
        status = json.loads(robotctl(endpoint, "status", "--json").stdout)
    assert good.returncode == 0, good.stderr
    got = json.loads(good.stdout)
    assert got["correction"]["alpha"] == pytest.approx(0.02)
    assert got["correction"]["scale"] == pytest.approx(1.01)
    assert "applied" not in got
    assert bad.returncode == 1 and "refused" in bad.stderr and "larger than the square" in (
        bad.stderr)
    assert status["status"]["link"]["state"] == "up"


def test_a_correction_beyond_robotds_bounds_is_neither_applied_nor_written(
        tmp_path: Path) -> None:
    """Corrections multiply: from a live factor of 1.19, one more pass giving 1.8 % made
    1.211, past the factor's 1.2. --write had written it, and robotd then refused to start."""
    toml = tmp_path / "robotd.toml"
    toml.write_text("[controller.geometry]\nradius_factor_left = 1.19\n")
    with robotd(tmp_path, toml.read_text()) as endpoint:
        measured = ("calibrate", "--size", "1", "--measured=0,0.9,0,0.9")
        written = robotctl(endpoint, *measured, "--write", str(toml), "--json")
        applied = robotctl(endpoint, *measured, "--apply")
        computed = robotctl(endpoint, *measured)  # compute only: shown, not refused
        after = robotctl(endpoint, "calibrate", "--measured=0,0,0,0", "--json")
        # within the bounds: the file and the plot are said (they had gone unmentioned)
        other = tmp_path / "other.toml"
        other.write_text("")
        said = robotctl(endpoint, "calibrate", "--size", "1", "--measured=0,0.001,0,0.001",
                        "--write", str(other), "--plot", str(tmp_path / "p.png"))
    assert said.returncode == 0, said.stderr
    assert f"written to {other}" in said.stdout and f"plot: {tmp_path / 'p.png'}" in said.stdout
    assert "not applied" not in said.stdout
    for done in (written, applied):
        assert done.returncode == 1, done.stdout + done.stderr
        assert "outside robotd's bounds" in done.stderr and "radius_factor_left" in done.stderr
    # what was measured is reported all the same
    assert json.loads(written.stdout)["corrected"]["radius_factor_left"] > 1.2
    assert "D_R/D_L" in applied.stdout
    assert computed.returncode == 0 and "robotd would refuse it" in computed.stdout
    assert toml.read_text() == "[controller.geometry]\nradius_factor_left = 1.19\n"
    assert json.loads(after.stdout)["live"]["radius_factor_left"] == 1.19  # nor applied


def test_refused_while_a_goal_is_active(tmp_path: Path) -> None:
    with robotd(tmp_path, "") as endpoint:
        assert robotctl(endpoint, "goto", "3", "0").returncode == 0
        done = robotctl(endpoint, "calibrate", "--truth")
        robotctl(endpoint, "stop")
    assert done.returncode == 1 and "refused: a goal is active" in done.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--measured", "1,2,3"], "give 4 numbers"),
        (["--measured", "0.1,0.1,nan,0"], "must be finite"),
        (["--measured", "0.1,0.1,x,0"], "not a number"),
        (["--size", "50"], "must be in 0.2..5 m"),
        (["--runs", "9"], "runs must be 1..5"),
        (["--straight-measured", "1.0"], "--straight-measured goes with --measured"),
        (["--truth", "--plot", "out.jpg"], "a plot is a PNG"),
        # checked before the robot drives (it had driven 24 s, then lost the correction)
        (["--truth", "--write", "/nonexistent/robotd.toml"], "--write: no such directory"),
        (["--truth", "--plot", "/nonexistent/u.png"], "--plot: no such directory"),
        (["--truth", "--write", "/tmp/no-such-robotd.toml"], "--write: no such file"),
        (["--truth", "--verify"], "--verify goes with --apply"),
        (["--measured", "0,0,0,0", "--apply", "--verify"], "not with --measured"),
        ([], "no way to measure"),  # stdin is not a terminal: never waits on it
    ],
)
def test_bad_arguments_are_usage_errors(argv: list[str], message: str) -> None:
    done = robotctl("tcp/127.0.0.1:1", "calibrate", *argv, timeout=20)
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_a_config_file_that_cannot_be_edited_is_refused_before_driving(tmp_path: Path) -> None:
    inline = tmp_path / "inline.toml"
    inline.write_text("[controller]\ngeometry = { radius = 0.033 }\n")
    done = robotctl("tcp/127.0.0.1:1", "calibrate", "--truth", "--write", str(inline),
                    timeout=20)
    assert done.returncode == 1 and "inline table" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    folder = robotctl("tcp/127.0.0.1:1", "calibrate", "--truth", "--write", str(tmp_path),
                      timeout=20)
    assert folder.returncode == 2 and "--write: not a file" in folder.stderr


def test_a_mis_sized_robot_is_refused_after_the_straight_run(tmp_path: Path) -> None:
    """Wheels 21 % larger than configured: the straight run knew it, yet calibrate drove both
    squares (1.21 m sides, 109 degree turns) before refusing with "measure again"."""
    with robotd(tmp_path, "[simulation]\nradius_left = 0.040\nradius_right = 0.040\n") as ep:
        done = robotctl(ep, "calibrate", "--size", "0.3", "--truth", timeout=120)
        odom = json.loads(robotctl(ep, "status", "--json").stdout)["odom"]
    assert done.returncode == 1, done.stdout + done.stderr
    assert "went 1.21" in done.stderr and "radius or counts_per_rev is wrong" in done.stderr
    # Not even driven back: the only goal was the straight run's (0.3 m by its odometry).
    assert odom["x"] == pytest.approx(0.3, abs=0.03), odom


@pytest.mark.slow
def test_each_run_measured_by_hand_starts_on_the_mark_the_verify_runs_too(
        tmp_path: Path) -> None:
    """--verify drove its first square at once after the last measurement was typed, from
    where the robot stood: its error carried the whole last run's."""
    import os
    import pty
    import select
    import subprocess
    import sys
    import time

    with robotd(tmp_path, "") as endpoint:
        main, child = pty.openpty()
        proc = subprocess.Popen(
            [sys.executable, "-m", "robotctl", "--name", "bringup", "--connect", endpoint,
             "calibrate", "--size", "0.3", "--apply", "--verify"],
            stdin=child, stdout=child, stderr=child)
        os.close(child)
        said, marks, measures = b"", 0, 0
        deadline = time.monotonic() + 300
        try:
            while proc.poll() is None:
                assert time.monotonic() < deadline, said.decode(errors="replace")[-2000:]
                if not select.select([main], [], [], 0.2)[0]:
                    continue
                try:
                    said += os.read(main, 4096)
                except OSError:  # the child closed its side
                    break
                if said.count(b"start mark, facing") > marks:
                    marks += 1
                    os.write(main, b"\n")
                if said.count(b"where did the robot stop") > measures:
                    measures += 1  # the straight run went 0.3 m; the squares come back
                    os.write(main, b"0.3 0\n" if measures == 1 else b"0 0\n")
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            os.close(main)
    assert proc.returncode == 0, said.decode(errors="replace")[-2000:]
    # measured: the straight run, cw, ccw, then the verify's cw and ccw; each after the first
    # waits for the robot on the mark
    assert (measures, marks) == (5, 4), said.decode(errors="replace")[-2000:]
