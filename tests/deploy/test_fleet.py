"""A fleet on one machine: two robotd --sim (alpha, beta) behind one secured router.

The router is a Python session in router mode with deploy/zenoh/fleet-router.json5 (standing in
for zenohd); each daemon runs fleet-robot.json5 with its own certificate (CN = its name) and
connects to it; the operator and viewer use the single-robot client configs. What must hold:
`robotctl list` shows both; each robot obeys only its own keys; one robot cannot command the
other; a viewer cannot command either.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.conftest import console_script, unavailable
from tests.daemon_harness import Robotd, running_robotd

from .secure import (
    Inbox,
    config,
    free_port,
    localized,
    make_certs,
    session,
    wait_for,
)

ROBOTCTL = console_script("robotctl")
NAMES = ("alpha", "beta")

if shutil.which("openssl") is None:
    unavailable("openssl not installed", "apt install openssl")


@dataclass
class Fleet:
    port: int
    certs: Path
    work: Path
    robots: dict[str, Robotd] = field(default_factory=dict)

    @property
    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.port}"

    def client_config(self, who: str) -> zenoh.Config:
        """operator / viewer: the single-robot client configs; a robot name: its certificate."""
        if who in NAMES:
            cfg = config(self.robot_config(who), connect=self.endpoint)
            cfg.insert_json5("mode", '"client"')
            return cfg
        return config(localized(f"{who}-mtls.json5", self.certs, self.work),
                      connect=self.endpoint)

    def robot_config(self, name: str) -> Path:
        base = localized("fleet-robot.json5", self.certs, self.work)
        out = self.work / f"fleet-robot-{name}.json5"
        out.write_text(base.read_text().replace("/robot.crt", f"/{name}.crt")
                       .replace("/robot.key", f"/{name}.key"))
        return out


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    work = tmp_path_factory.mktemp("fleet")
    certs = work / "certs"
    done = make_certs(certs, "--name", "router", clients=("operator", "viewer", *NAMES))
    assert done.returncode == 0, done.stderr
    f = Fleet(free_port(), certs, work)
    with contextlib.ExitStack() as stack:
        # The router first: the robots are Zenoh clients, which refuse to start without it.
        router = zenoh.open(config(localized("fleet-router.json5", certs, work),
                                   listen=f.endpoint))
        stack.callback(router.close)
        for name in NAMES:
            (work / name).mkdir()
            f.robots[name] = stack.enter_context(running_robotd(
                work / name, "--zenoh-config", str(f.robot_config(name)),
                "--connect", f.endpoint, name=name, listen=None, link_up=False))
        with session(f.client_config("operator")) as op:
            def both_alive() -> bool:
                for name, robot in f.robots.items():
                    assert robot.alive(), f"robotd {name} exited: {robot.stderr()[-3000:]}"
                alive = {str(r.ok.key_expr) for r in op.liveliness().get("robot/*/alive",
                                                                         timeout=1.0)
                         if r.ok is not None}
                return alive == {f"robot/{n}/alive" for n in NAMES}
            wait_for(both_alive, timeout=30, step=0.2)
        yield f


class Watch:
    """Both robots' odometry, as the operator sees it."""

    def __init__(self, s: zenoh.Session) -> None:
        self.inbox = {n: Inbox() for n in NAMES}
        self._subs = [s.declare_subscriber(f"robot/{n}/odom", self.inbox[n]) for n in NAMES]

    def last(self, name: str) -> dict[str, Any] | None:
        items = self.inbox[name].items
        return json.loads(items[-1]) if items else None

    def at_rest(self) -> dict[str, dict[str, Any]] | None:
        """Both robots' last odom once both stand still with no command, else None."""
        lasts = {}
        for n in NAMES:
            o = self.last(n)
            if o is None or o["cmd_v"] != 0 or abs(o["v"]) >= 1e-9:
                return None
            lasts[n] = o
        return lasts

    def commanded(self, name: str, since: int) -> bool:
        return any(json.loads(p)["cmd_v"] != 0 for p in self.inbox[name].items[since:])


def drive(client: zenoh.Session, name: str, seconds: float = 1.0) -> None:
    for _ in range(round(seconds * 10)):
        client.put(f"robot/{name}/cmd_vel", json.dumps({"linear": 0.2, "angular": 0.0}))
        time.sleep(0.1)


def test_robotctl_lists_both_robots(fleet: Fleet) -> None:
    cfg = localized("operator-mtls.json5", fleet.certs, fleet.work)
    done = subprocess.run([str(ROBOTCTL), "--zenoh-config", str(cfg), "--connect",
                           fleet.endpoint, "list", "--json"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert [r["name"] for r in rows] == list(NAMES)
    assert all(r["status"] and r["status"]["name"] == r["name"] for r in rows)


def test_each_robot_obeys_only_its_own_keys(fleet: Fleet) -> None:
    with session(fleet.client_config("operator")) as op:
        watch = Watch(op)
        start = wait_for(watch.at_rest, timeout=30)
        since = {n: len(watch.inbox[n].items) for n in NAMES}
        drive(op, "alpha")
        wait_for(lambda: len(watch.inbox["beta"].items) >= since["beta"] + 15)
        assert watch.commanded("alpha", since["alpha"])
        assert not watch.commanded("beta", since["beta"])
        alpha, beta = watch.last("alpha"), watch.last("beta")
        assert alpha is not None and beta is not None
        assert alpha["x"] - start["alpha"]["x"] > 0.05
        assert beta["x"] == pytest.approx(start["beta"]["x"], abs=1e-9)


@pytest.mark.parametrize("intruder", ["beta", "viewer"])
def test_no_one_else_can_drive_alpha(fleet: Fleet, intruder: str) -> None:
    """Robot beta's certificate, or a viewer's, does not let anyone command robot alpha."""
    with session(fleet.client_config("operator")) as op, \
            session(fleet.client_config(intruder)) as other:
        watch = Watch(op)
        wait_for(watch.at_rest, timeout=30)
        since = len(watch.inbox["alpha"].items)
        drive(other, "alpha")
        wait_for(lambda: len(watch.inbox["alpha"].items) >= since + 15)
        assert not watch.commanded("alpha", since)


def test_a_robot_cannot_impersonate_another(fleet: Fleet) -> None:
    """Odometry published under alpha's name with beta's certificate reaches nobody."""
    with session(fleet.client_config("operator")) as op, \
            session(fleet.client_config("beta")) as beta:
        watch = Watch(op)
        wait_for(lambda: len(watch.inbox["alpha"].items) >= 3)
        for _ in range(10):
            beta.put("robot/alpha/odom", json.dumps({"fake": True}))
            time.sleep(0.02)
        n = len(watch.inbox["alpha"].items)
        wait_for(lambda: len(watch.inbox["alpha"].items) >= n + 10)
    assert not [p for p in watch.inbox["alpha"].items if "fake" in p]
