"""robotctl check against a real robotd --sim wired wrong in each usual way: it names the
fault, prints the fix, and with the fix applied the next check passes."""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.bringup.live import NAME, robotctl, robotd, session

FAULTS = {
    "invert_motor_left": ("inverted motor (left)", {"invert_motor_left": True}),
    "invert_motor_right": ("inverted motor (right)", {"invert_motor_right": True}),
    "invert_encoder_left": ("inverted encoder (left)", {"invert_encoder_left": True}),
    "invert_encoder_right": ("inverted encoder (right)", {"invert_encoder_right": True}),
    "swap_motors": ("swapped motors", {"swap_motors": True}),
    "swap_encoders": ("swapped encoders", {"swap_encoders": True}),
    "dead_encoder_left": ("dead encoder (left)", {}),
    "dead_encoder_right": ("dead encoder (right)", {}),
}


def check(endpoint: str, *extra: str) -> tuple[int, dict]:
    done = robotctl(endpoint, "check", "--json", *extra)
    assert done.returncode in (0, 1), done.stderr
    return done.returncode, json.loads(done.stdout)


def applied(fix_lines: list[str]) -> str:
    """The printed lines as the user pastes them into robotd.toml."""
    return "\n".join(fix_lines) + "\n"


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_check_names_the_fault_and_its_fix_makes_the_next_check_pass(
    fault: str, tmp_path: Path
) -> None:
    name, fix = FAULTS[fault]
    with robotd(tmp_path, f"[simulation]\n{fault} = true\n") as endpoint:
        rc, got = check(endpoint, "--truth")
        text = robotctl(endpoint, "check", "--truth")
    assert rc == 1 and got["faults"] == [name] and got["fix"] == fix
    assert text.returncode == 1 and f"FAULT: {name}" in text.stdout
    if fix:
        config = applied(got["fix_lines"]) + f"[simulation]\n{fault} = true\n"
        assert all(f"    {line}" in text.stdout for line in got["fix_lines"])
    else:  # a dead encoder is fixed by hand: the wire repaired, no fault left
        assert "check its 5 V, GND and A/B wires" in text.stdout
        config = ""
    with robotd(tmp_path, config) as endpoint:
        rc, again = check(endpoint, "--truth")
    assert rc == 0 and again["ok"] and again["faults"] == [], again


def test_right_wiring_exit_0_and_motors_left_at_zero(tmp_path: Path) -> None:
    with robotd(tmp_path, "") as endpoint:
        done = robotctl(endpoint, "check", "--answers", "lf,rf")
        status = json.loads(robotctl(endpoint, "status", "--json").stdout)
        echo = robotctl(endpoint, "echo", "wheels", "--count", "1", "--json", timeout=10)
    assert done.returncode == 0 and "wiring OK" in done.stdout, done.stderr
    assert "counts left +" in done.stderr
    assert echo.returncode == 0, echo.stderr
    wheels = json.loads(echo.stdout.splitlines()[0])
    assert wheels["left"]["pwm"] == 0 and wheels["right"]["pwm"] == 0
    assert status["status"]["link"]["state"] == "up"


def test_a_max_wheel_speed_under_the_spin_bound_bounds_the_spin(tmp_path: Path) -> None:
    """check was refused with "target 8.0 is beyond max_wheel_speed", a target the user never
    gave: the spin's bound (--max-speed) is now the daemon's max_wheel_speed if lower."""
    with robotd(tmp_path, "[controller]\nmax_wheel_speed = 20.0\n") as endpoint:
        done = robotctl(endpoint, "check", "--answers", "lf,rf", "--max-speed", "30")
    assert done.returncode == 0 and "wiring OK" in done.stdout, done.stdout + done.stderr
    assert "beyond max_wheel_speed" not in done.stdout + done.stderr


def test_without_an_answer_both_candidates_are_named(tmp_path: Path) -> None:
    with robotd(tmp_path, "[simulation]\nswap_motors = true\n") as endpoint:
        rc, got = check(endpoint)  # stdin is not a terminal: it does not wait
        answered_rc, answered = check(endpoint, "--answers", "right-forward,left-forward")
    assert rc == 1 and sorted(got["faults"]) == ["swapped encoders", "swapped motors"]
    assert [c["fix"] for c in got["candidates"]] == [{"swap_encoders": True},
                                                      {"swap_motors": True}]
    assert answered_rc == 1 and answered["fix"] == {"swap_motors": True}


def test_refused_while_a_goal_is_active(tmp_path: Path) -> None:
    with robotd(tmp_path, "") as endpoint:
        goal = robotctl(endpoint, "goto", "2", "0")
        done = robotctl(endpoint, "check", "--truth")
        robotctl(endpoint, "stop")
    assert goal.returncode == 0, goal.stderr
    assert done.returncode == 1 and "refused: a goal is active" in done.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--answers", "left-forward"], "give two answers"),
        (["--answers", "lf,sideways"], "not an answer"),
        (["--pwm", "200"], "check PWM must be <= 127"),
        (["--pwm", "nan"], "must be finite"),
        (["--duration", "30"], "must be <= 3 s"),
        (["--answers", "lf,rf", "--truth"], "not allowed with"),
    ],
)
def test_bad_arguments_are_usage_errors(argv: list[str], message: str) -> None:
    done = robotctl("tcp/127.0.0.1:1", "check", *argv, timeout=20)
    assert done.returncode == 2 and message in done.stderr


def test_estop_refuses_and_interrupts_the_check(tmp_path: Path) -> None:
    with robotd(tmp_path, "") as endpoint:
        proc = subprocess.Popen(
            [sys.executable, "-m", "robotctl", "--name", NAME, "--connect", endpoint, "check",
             "--truth", "--duration", "3"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        events: queue.Queue[dict] = queue.Queue()
        with session(endpoint) as s:
            sub = s.declare_subscriber(f"robot/{NAME}/events",
                                       lambda m: events.put(json.loads(m.payload.to_bytes())))
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                with contextlib.suppress(queue.Empty):
                    if events.get(timeout=0.2)["kind"] == "tune_started":
                        break
            s.put(f"robot/{NAME}/estop", json.dumps({"reason": "test"}))
            sub.undeclare()
        out, err = proc.communicate(timeout=30)
        latched = robotctl(endpoint, "check", "--truth")
        echo = robotctl(endpoint, "echo", "wheels", "--count", "1", "--json", timeout=10)
    assert proc.returncode == 1 and "check interrupted" in err, out + err
    assert latched.returncode == 1 and "e-stop latched" in latched.stderr, latched.stderr
    wheels = json.loads(echo.stdout.splitlines()[0])
    assert wheels["left"]["pwm"] == 0 and wheels["right"]["pwm"] == 0
