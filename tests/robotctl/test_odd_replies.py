"""robotctl against a robot on the bus that answers in odd shapes: a clear line or a "?", never
a traceback (one odd robot must not break `list` for all of them)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from tests.conftest import pick_free_port


class FakeRobot:
    """A liveliness token and the status and config queryables, answering what it is told."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.endpoint = f"tcp/127.0.0.1:{pick_free_port()}"
        self.status: Any = {"mode": "idle", "link": {"state": "up"}}
        self.config: Any = {}  # a str is sent as is; None answers with an error
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        self.session = zenoh.open(conf)
        self._held = [
            self.session.liveliness().declare_token(f"robot/{name}/alive"),
            self.session.declare_queryable(f"robot/{name}/status", self._status),
            self.session.declare_queryable(f"robot/{name}/config", self._config),
        ]

    def _status(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.status))

    def _config(self, query: zenoh.Query) -> None:
        if self.config is None:
            query.reply_err("nope")
        else:
            text = self.config if isinstance(self.config, str) else json.dumps(self.config)
            query.reply(query.key_expr, text)

    def ctl(self, *argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "robotctl", "--name", self.name, "--connect", self.endpoint,
             *argv], capture_output=True, text=True, timeout=60, check=False)

    def close(self) -> None:
        for held in self._held:
            held.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeRobot]:
    robot = FakeRobot("odd")
    try:
        yield robot
    finally:
        robot.close()


@pytest.mark.parametrize("status", [
    {"mode": "idle", "loop": {"lateness": None}},
    {"mode": "idle", "loop": {"lateness": {"p50_ms": None, "p99_ms": "slow"}}},
    "hello",
    [1, 2],
], ids=["lateness-null", "lateness-not-numbers", "a-string", "a-list"])
def test_status_of_an_odd_shape(fake: FakeRobot, status: Any) -> None:
    fake.status = status
    proc = fake.ctl("status")
    assert "Traceback" not in proc.stderr, proc.stderr
    if isinstance(status, dict):
        assert proc.returncode == 0 and "lateness p50 ? ms" in proc.stdout
    else:
        assert proc.returncode == 1 and "published no status" in proc.stderr


def test_list_with_an_odd_robot(fake: FakeRobot) -> None:
    fake.status = {"mode": None, "link": None, "firmware": "x", "estop": "yes", "twins": 3}
    proc = fake.ctl("list")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "mode=None" in proc.stdout and "E-STOP" not in proc.stdout
    fake.status = {"mode": "stop", "estop": {"latched": True}, "twins": ["ab"]}
    assert "E-STOP TWINS" in fake.ctl("list").stdout


@pytest.mark.parametrize(("config", "expected"), [
    (None, "no readable config from odd: nope"),
    ("not json", "no readable config from odd"),
    ([1, 2], "no PID gains in the config reply of odd"),
], ids=["an-error", "not-json", "a-list"])
def test_gains_get_of_an_odd_config(fake: FakeRobot, config: Any, expected: str) -> None:
    fake.config = config
    proc = fake.ctl("gains", "get")
    assert proc.returncode == 1 and expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_gains_set_with_a_reply_that_is_not_json(fake: FakeRobot) -> None:
    fake.config = "not json"
    proc = fake.ctl("gains", "set", "left", "kp=1")
    assert proc.returncode == 1 and "may or may not have been applied" in proc.stderr


def test_check_of_an_odd_geometry(fake: FakeRobot) -> None:
    fake.status = {"mode": "idle", "link": {"state": "up"}, "sim": True}
    fake.config = {"config": {"controller": {"geometry": {"counts_per_rev_left": "abc"}}}}
    proc = fake.ctl("check", "--truth")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "counts_per_rev_left is no positive number: 'abc'" in proc.stderr


def test_a_name_not_on_the_bus_is_told_the_names_that_are(fake: FakeRobot) -> None:
    """`robotd 'bot' is not on the bus` left a user whose robot is named otherwise guessing."""
    proc = subprocess.run(
        [sys.executable, "-m", "robotctl", "--name", "bot", "--connect", fake.endpoint,
         "status"], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 1
    assert "robotd 'bot' is not on the bus" in proc.stderr
    assert "on the bus: odd (--name NAME)" in proc.stderr, proc.stderr


def test_a_release_refused_for_a_new_press_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    """Pressed again while robotctl resent its release, it had ended with "is this session
    allowed to publish?" instead of why the release was refused."""
    import argparse
    import contextlib

    from robotctl import cmd_safety
    from robotctl.cli import CommandFailed

    seen = iter([{"latched": True, "presses": 1, "source": "web"},
                 {"latched": True, "presses": 2, "source": "web"}])
    sent: list[dict] = []
    monkeypatch.setattr(cmd_safety, "open_session", lambda args: contextlib.nullcontext())
    monkeypatch.setattr(cmd_safety, "require_alive", lambda *a: None)
    monkeypatch.setattr(cmd_safety, "_estop_status", lambda *a: next(seen))
    monkeypatch.setattr(cmd_safety, "put_json", lambda s, k, payload: sent.append(payload))
    args = argparse.Namespace(name="bot", reason=None, json=False)
    with pytest.raises(CommandFailed, match="the e-stop was pressed again"):
        cmd_safety.cmd_release(args)
    assert sent == [{"presses": 1}]
