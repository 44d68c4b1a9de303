"""robotctl's pure parts: key handling, argument checking, gain parsing."""

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robotctl.cli import UsageError
from robotctl.cmd_live import gains_change, parse_gain_assignments, pid_section
from robotctl.teleop import KeyReader, TeleopState


def parse_keys(data: str) -> list[str]:
    """The actions of one chunk of input read on its own."""
    return KeyReader().feed(data)


def test_arrow_keys_and_wasd_map_to_the_same_actions() -> None:
    assert parse_keys("\x1b[A\x1b[B\x1b[C\x1b[D") == ["up", "down", "right", "left"]
    assert parse_keys("\x1bOA") == ["up"]  # application cursor mode (tmux)
    assert parse_keys("wsadWq ") == ["up", "down", "left", "right", "up", "quit", "zero"]
    assert parse_keys("xyz\x1b[Z") == []  # unknown keys are ignored
    # Other sequences are ignored whole: their last letter had counted as a WASD key.
    assert parse_keys("\x1b[1;5A\x1b[1;2D\x1bOS\x1bOQ\x1b[15~") == []
    assert parse_keys("\x1b[[A\x1b[[B\x1b[[C\x1b[[D\x1b[[E") == []  # Linux console F1-F5
    assert parse_keys("\x1b[1;5Aw") == ["up"]
    assert parse_keys("\x1b q") == ["zero", "quit"]  # a lone Escape swallows no key


def test_a_sequence_cut_between_reads_waits_for_its_rest() -> None:
    keys = KeyReader()
    assert keys.feed("\x1b") == []
    assert keys.feed("[A") == ["up"]  # had been "[", then "a": left
    assert keys.feed("\x1b[1;") == [] and keys.feed("5A") == []
    assert keys.feed("\x1bO") == [] and keys.feed("Sd") == ["right"]
    assert keys.feed("\x1b[") == [] and keys.feed("[") == [] and keys.feed("Aw") == ["up"]


def test_teleop_steps_signs_and_stop() -> None:
    s = TeleopState(linear_step=0.1, angular_step=0.5)
    s = s.press("up").press("up").press("left")
    assert (s.linear, s.angular) == (0.2, 0.5)  # left = counter-clockwise = positive w
    s = s.press("right").press("right")
    assert s.angular == -0.5
    s = s.press("zero")
    assert (s.linear, s.angular) == (0.0, 0.0)
    s = s.press("faster")
    assert s.linear_step == pytest.approx(0.2)
    q = s.press("up").press("quit")
    assert q.quit and (q.linear, q.angular) == (0.0, 0.0)


@given(st.lists(st.sampled_from(["up", "down", "left", "right", "zero", "faster", "slower"])))
def test_teleop_never_exceeds_its_limits(actions: list[str]) -> None:
    s = TeleopState()
    for a in actions:
        s = s.press(a)
        assert abs(s.linear) <= s.max_linear and abs(s.angular) <= s.max_angular


def test_gain_assignments() -> None:
    assert parse_gain_assignments(["kp=1.5", "ki=0"]) == {"kp": 1.5, "ki": 0.0}
    for bad in (["kq=1"], ["kp"], ["kp=abc"], ["kp=nan"], ["ki=inf"], []):
        with pytest.raises(UsageError):
            parse_gain_assignments(bad)


def test_pid_section_and_change_payload() -> None:
    reply = {
        "revision": 3,
        "config": {"controller": {"pid_left": {"kp": 1}, "pid_right": {"kp": 2}}},
    }
    assert pid_section(reply) == {"left": {"kp": 1}, "right": {"kp": 2}}
    assert pid_section({"config": {"nothing": 1}}) == {}
    assert gains_change("both", {"kp": 3.0}) == {
        "controller": {"pid_left": {"kp": 3.0}, "pid_right": {"kp": 3.0}}
    }
    assert gains_change("right", {"ki": 1.0}) == {"controller": {"pid_right": {"ki": 1.0}}}


@pytest.mark.parametrize(
    "argv",
    [
        ["cmd-vel", "nan", "0"],
        ["cmd-vel", "0.1"],
        ["cmd-vel", "0.1", "0", "--duration", "-1"],
        ["goto", "1", "inf"],
        ["gains", "set", "middle", "kp=1"],
        ["gains", "set", "left", "kp=oops"],
        ["nosuchcommand"],
        # names and keys that would address other robots' keys, or none (were tracebacks)
        ["--name", "", "status"],
        ["--name", "a*", "status"],
        ["--name", "r1/x", "status"],
        ["echo", ""],
        ["echo", "x?y"],
        ["replay", "run.mcap", "--as", "*"],
        # robotd's own bounds, before anything drives: the daemon had refused them (exit 1),
        # and step's --band failed after the wheel had run for its whole duration
        ["step", "left", "5", "--band", "1.5"],
        ["step", "left", "5", "--duration", "100"],
        ["tune", "left", "--duration", "61"],
        ["tune", "left", "--hysteresis", "20"],
        ["step", "left", "5", "--plot", "/"],
    ],
)
def test_wrong_usage_exits_2_with_a_message(argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robotctl", *argv], capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2, proc.stderr
    assert "error" in proc.stderr


@pytest.mark.parametrize(
    "argv",
    [
        ["status"],
        ["echo", "odom"],
        ["cmd-vel", "0.1", "0", "--duration", "1"],
        ["goto", "1", "0", "--wait"],
        ["stop"],
        ["gains", "get"],
        ["gains", "set", "both", "kp=1"],
        ["list"],
        ["step", "left", "5"],
        ["tune", "left", "--method", "relay"],
    ],
)
def test_unreachable_daemon_exits_1_and_says_where(free_port: int, argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robotctl", "--connect", f"tcp/127.0.0.1:{free_port}", *argv],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 1, proc.stderr
    assert f"127.0.0.1:{free_port}" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("batches", "text"), [(True, "telemetry one batch per tick"),
                                                (False, "telemetry one frame per sample")])
def test_status_says_how_telemetry_comes(batches: bool, text: str) -> None:
    from robotctl.cmd_live import format_status

    status = {"mode": "idle", "firmware": "1.1.0",
              "link": {"state": "up", "port": "/dev/x", "reason": "ok", "batches": batches}}
    assert any(line.startswith("firmware  1.1.0") and text in line
               for line in format_status("bot", status, None))


def test_status_says_a_latched_estop_and_twins() -> None:
    """An operator asking why a latched robot does not move saw only `mode stop`."""
    from robotctl.cmd_live import format_status

    status = {"mode": "stop", "estop": {"latched": True, "source": "web", "reason": "bump"},
              "twins": ["3f" * 16]}
    lines = format_status("bot", status, None)
    assert "e-stop    LATCHED by web (bump): robotctl release to clear" in lines
    assert any(line.startswith("twins     ") and "3f3f" in line for line in lines)
    quiet = format_status("bot", {"mode": "idle", "estop": {"latched": False}, "twins": []},
                          None)
    assert not [line for line in quiet if line.startswith(("e-stop", "twins"))]


def test_a_plot_path_that_is_a_directory_is_wrong_usage(tmp_path: Path) -> None:
    """`--plot d.png` naming a directory ran the experiment, then ended in a traceback with
    its results unprinted."""
    (tmp_path / "d.png").mkdir()
    for command in (["step", "left", "5"], ["calibrate", "--measured", "0.01,0.02,-0.01,0.03"]):
        proc = subprocess.run([sys.executable, "-m", "robotctl", *command, "--plot",
                               str(tmp_path / "d.png")], capture_output=True, text=True,
                              timeout=30)
        assert proc.returncode == 2 and "not a file" in proc.stderr, proc.stderr


def test_a_plot_that_cannot_be_written_is_a_clear_failure(tmp_path: Path) -> None:
    """The disk full or the directory gone since the arguments were read."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robotctl.cli import CommandFailed
    from robotctl.tune_plots import save_figure

    fig, _ = plt.subplots()
    with pytest.raises(CommandFailed, match=r"could not write the plot .*gone/x\.png"):
        save_figure(fig, tmp_path / "gone" / "x.png", dpi=50)
    assert not plt.get_fignums()  # closed all the same


def test_teleop_asks_no_more_than_the_daemons_limits() -> None:
    """Asked beyond them (teleop's own 1 m/s against the daemon's 0.5), "s" had changed
    nothing the robot did until the asked speed came back under the daemon's limit."""
    from robotctl.teleop import within_daemon_limits

    config = {"config": {"controller": {"limits": {"linear": {"max_velocity": 0.5},
                                                   "angular": {"max_velocity": 9.0}}}}}
    state = within_daemon_limits(TeleopState(), config)
    assert (state.max_linear, state.max_angular) == (0.5, 4.0)  # the lower of the two
    for _ in range(30):
        state = state.press("up")
    assert state.press("down").linear == 0.45
    for odd in ({}, [], {"config": {"controller": {"limits": {"linear": {"max_velocity": None}}}}},
                {"config": {"controller": {"limits": {"linear": {"max_velocity": True}}}}}):
        assert within_daemon_limits(TeleopState(), odd) == TeleopState()


def test_a_refused_apply_is_said_after_the_results(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A refused or unanswered --apply had ended tune before its K_u, P_u and gains were
    printed: an 8 s relay for nothing."""
    import argparse

    from robotctl import cmd_tune
    from robotctl.tune_experiment import ExperimentFailed

    def refused(*_args: object, **_kw: object) -> None:
        raise ExperimentFailed("no answer from robot/bot/config within 2 s")

    monkeypatch.setattr(cmd_tune, "_apply", refused)
    applied, error = cmd_tune._try_apply(None, argparse.Namespace(), gains=None)
    assert applied is None and error == "no answer from robot/bot/config within 2 s"
    args = argparse.Namespace(plot=None, json=False)
    print("K_u = 1.0")  # the results, printed first by the command
    assert cmd_tune._finish(args, lambda _path: None, error) == 1
    out, err = capsys.readouterr()
    assert out == "K_u = 1.0\n" and err == f"robotctl: --apply: {error}\n"
    assert cmd_tune._finish(args, lambda _path: None, None) == 0


def test_a_plot_path_is_returned_as_it_was_checked(monkeypatch: pytest.MonkeyPatch,
                                                   tmp_path: Path) -> None:
    """`--plot=~/x.png` was checked expanded and handed on as typed: the step drove, then
    the plot failed."""
    from robotctl.argtypes import png_path

    monkeypatch.setenv("HOME", str(tmp_path))
    assert png_path("~/x.png") == str(tmp_path / "x.png")
