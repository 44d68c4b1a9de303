"""robotd --sim behind the shipped secure configs: only an operator's cmd_vel moves the robot.

The daemon runs as a subprocess with `--zenoh-config` (the shipped robot-mtls / robot-usrpwd
config with certificate paths pointed at a temporary directory) and `--listen` on a free
loopback port. The simulated base's odometry is the ground truth: a viewer's or a stranger's
command must leave it where it was, an operator's must move it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.conftest import console_script, unavailable
from tests.daemon_harness import Robotd, running_robotd

from .secure import (
    REPO,
    ZENOH_DIR,
    Inbox,
    cannot_open,
    config,
    free_port,
    localized,
    make_certs,
    session,
    wait_for,
)

ROBOTD = console_script("robotd")
KEYS = "robot/bot"

if shutil.which("openssl") is None:
    unavailable("openssl not installed", "apt install openssl")


@dataclass
class Daemon:
    scheme: str
    port: int
    certs: Path
    work: Path
    robotd: Robotd

    def client_config(self, who: str) -> zenoh.Config:
        path = localized(f"{who}-{self.scheme}.json5", self.certs, self.work)
        return config(path, connect=f"tls/127.0.0.1:{self.port}")


@pytest.fixture(scope="module", params=["mtls", "usrpwd"])
def daemon(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[Daemon]:
    work = tmp_path_factory.mktemp(f"robotd-{request.param}")
    certs = work / "certs"
    assert make_certs(certs, "--name", "bot").returncode == 0
    shutil.copy(ZENOH_DIR / "users.example.txt", certs / "users.txt")
    robot_config = localized(f"robot-{request.param}.json5", certs, work)
    port = free_port()
    # READY=1 comes after the first tick: the TLS listener and the liveliness token are up.
    with running_robotd(work, "--zenoh-config", str(robot_config), name="bot",
                        listen=f"tls/127.0.0.1:{port}", link_up=False) as robotd:
        yield Daemon(request.param, port, certs, work, robotd)


def odometry(inbox: Inbox) -> list[dict[str, Any]]:
    return [json.loads(p) for p in inbox.items]


def at_rest(inbox: Inbox) -> dict[str, Any] | None:
    """The latest odom sample once the robot stands still with no command, else None."""
    samples = odometry(inbox)
    last = samples[-1] if samples else None
    if last and last["cmd_v"] == 0 and abs(last["v"]) < 1e-9 and abs(last["w"]) < 1e-9:
        return last
    return None


def drive(client: zenoh.Session, seconds: float) -> None:
    """cmd_vel at 10 Hz (the deadman wants one within 0.5 s)."""
    for _ in range(round(seconds * 10)):
        client.put(f"{KEYS}/cmd_vel", json.dumps({"linear": 0.2, "angular": 0.0}))
        time.sleep(0.1)


def test_a_viewers_cmd_vel_does_not_move_the_robot(daemon: Daemon) -> None:
    odom = Inbox()
    with session(daemon.client_config("viewer")) as viewer:
        _sub = viewer.declare_subscriber(f"{KEYS}/odom", odom)  # the viewer may watch
        start = wait_for(lambda: at_rest(odom), timeout=30)
        seen = len(odom.items)
        drive(viewer, 1.0)
        wait_for(lambda: len(odom.items) >= seen + 15)  # >= 1.5 s of ticks after it began
    after = odometry(odom)[seen:]
    assert all(s["cmd_v"] == 0 for s in after)
    assert after[-1]["x"] == pytest.approx(start["x"], abs=1e-9)


def test_a_client_without_credentials_cannot_even_connect(daemon: Daemon) -> None:
    cfg = daemon.client_config("operator")
    if daemon.scheme == "mtls":
        cfg.insert_json5("transport/link/tls/connect_certificate", "null")
        cfg.insert_json5("transport/link/tls/connect_private_key", "null")
        cfg.insert_json5("transport/link/tls/enable_mtls", "false")
    else:
        cfg.insert_json5("transport/auth/usrpwd", '{"user": null, "password": null}')
    assert cannot_open(cfg)
    plain = daemon.client_config("operator")
    plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{daemon.port}"]))
    assert cannot_open(plain)


def test_a_viewer_gets_no_config(daemon: Daemon) -> None:
    with session(daemon.client_config("viewer")) as viewer:
        replies = list(viewer.get(f"{KEYS}/config", timeout=1.0))
    assert [r for r in replies if r.ok is not None] == []


def test_an_operators_cmd_vel_moves_the_robot(daemon: Daemon) -> None:
    odom = Inbox()
    with session(daemon.client_config("operator")) as op:
        _sub = op.declare_subscriber(f"{KEYS}/odom", odom)
        start = wait_for(lambda: at_rest(odom), timeout=30)
        drive(op, 1.0)
        replies = [r for r in op.get(f"{KEYS}/config", timeout=5.0) if r.ok is not None]
    samples = odometry(odom)
    assert any(s["cmd_v"] == pytest.approx(0.2) for s in samples)
    assert samples[-1]["x"] - start["x"] > 0.05
    assert len(replies) == 1  # and it may read (and so change) the config
    assert isinstance(json.loads(replies[0].ok.payload.to_string()), dict)


def robotctl(daemon: Daemon, who: str, *argv: str) -> subprocess.CompletedProcess[str]:
    cfg = localized(f"{who}-{daemon.scheme}.json5", daemon.certs, daemon.work)
    return subprocess.run(
        [str(ROBOTD.with_name("robotctl")), "--zenoh-config", str(cfg), "--connect",
         f"tls/127.0.0.1:{daemon.port}", *argv],
        capture_output=True, text=True, timeout=60, check=False)


def test_robotctl_list_and_status_work_for_a_viewer(daemon: Daemon) -> None:
    listed = robotctl(daemon, "viewer", "list", "--json")
    assert listed.returncode == 0, listed.stderr
    assert [row["name"] for row in json.loads(listed.stdout)] == ["bot"]
    status = robotctl(daemon, "viewer", "status", "--json")
    assert status.returncode == 0, status.stderr
    assert json.loads(status.stdout)["status"]["link"]


def test_a_viewers_robotctl_cmd_vel_exits_1_and_an_operators_exits_0(daemon: Daemon) -> None:
    denied = robotctl(daemon, "viewer", "cmd-vel", "0.1", "0", "--duration", "1")
    assert denied.returncode == 1
    assert "did not obey" in denied.stderr
    allowed = robotctl(daemon, "operator", "cmd-vel", "0.1", "0", "--duration", "1")
    assert allowed.returncode == 0, allowed.stderr


def test_operators_tune_and_release_viewers_may_only_latch(daemon: Daemon) -> None:
    latched = robotctl(daemon, "viewer", "estop", "seen from the viewer")
    assert latched.returncode == 0, latched.stderr
    refused = robotctl(daemon, "viewer", "release")
    assert refused.returncode == 1 and "latched=True" in refused.stderr
    released = robotctl(daemon, "operator", "release")
    assert released.returncode == 0, released.stderr
    # longer than the experiment's deadman (1 s): its keep-alives (tune/alive) pass the ACL
    step = robotctl(daemon, "operator", "step", "left", "4", "--duration", "2.5", "--json")
    assert step.returncode == 0, step.stderr
    assert json.loads(step.stdout)["end"].startswith("tune_done")


# docs/deploy.md, "Secure the bus": the [zenoh] keys the example robotd.toml sets explicitly
# would override the secure file's mode and endpoints, so they are commented out.
DOCUMENTED_EDIT = [
    ("\nmode = ", "\n# mode = "),
    ("\nlisten = ", "\n# listen = "),
    ("\nconnect = ", "\n# connect = "),
]


def secure_toml(tmp_path: Path, edit: bool) -> tuple[Path, int]:
    """deploy/robotd.toml pointing at robot-mtls.json5 (listening on a free loopback port)."""
    certs = tmp_path / "certs"
    assert make_certs(certs, "--name", "bot").returncode == 0
    port = free_port()
    zenoh_file = localized("robot-mtls.json5", certs, tmp_path)
    zenoh_file.write_text(zenoh_file.read_text().replace("tls/[::]:7447",
                                                         f"tls/127.0.0.1:{port}"))
    text = (REPO / "deploy" / "robotd.toml").read_text()
    assert "\n[zenoh]" in text
    if edit:  # in the [zenoh] section only ([foxglove] and [web] have a listen of their own)
        start = text.index("\n[zenoh]")
        end = text.index("\n[", start + 1)
        section = text[start:end]
        for old, new in DOCUMENTED_EDIT:
            assert section.count(old) <= 1, old  # once in [zenoh], or already commented out
            section = section.replace(old, new)
        text = text[:start] + section + text[end:]
    text = text.replace("\n[zenoh]", f'\n[zenoh]\nconfig_file = "{zenoh_file}"', 1)
    toml = tmp_path / "robotd.toml"
    toml.write_text(text)
    return toml, port


def test_the_example_config_edited_as_documented_serves_the_secure_bus(tmp_path: Path) -> None:
    toml, port = secure_toml(tmp_path, edit=True)
    with running_robotd(tmp_path, "--config", str(toml), listen=None,
                        link_up=False) as robotd:
        d = Daemon("mtls", port, tmp_path / "certs", tmp_path, robotd)
        odom = Inbox()
        with session(d.client_config("viewer")) as viewer:
            _sub = viewer.declare_subscriber(f"{KEYS}/odom", odom)
            wait_for(lambda: len(odom.items) >= 3)
        # Its banner had said `--connect tcp/127.0.0.1:7447`, which reaches nothing here.
        banner = robotd.stderr_path.read_text()
        assert "--zenoh-config OPERATOR.json5" in banner and "--connect tcp/" not in banner


def test_a_plain_tcp_listener_on_top_of_the_secure_file_fails_closed(tmp_path: Path) -> None:
    """A `--listen tcp/...` flag (or an uncommented `listen` in robotd.toml) meets the secure
    file's TLS-only protocol list: robotd refuses to start rather than serve the bus without
    TLS."""
    toml, _ = secure_toml(tmp_path, edit=False)
    done = subprocess.run([str(ROBOTD), "--sim", "--config", str(toml), "--listen",
                           f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs")],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2  # a configuration error: systemd does not restart it for ever
    assert "Unsupported protocol: tcp" in done.stderr and "give tls/... endpoints" in done.stderr
