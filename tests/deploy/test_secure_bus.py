"""The secured bus of deploy/zenoh on loopback, with plain Zenoh sessions standing in for robotd.

A "robot" session opens the shipped robot config (mutual TLS, or TLS + user/password), with its
listener moved to 127.0.0.1:<free port>; clients open the shipped operator / viewer configs.
What must hold: an operator's cmd_vel arrives; a viewer reads odom but its cmd_vel, its config
queries and its fake telemetry go nowhere; a client without credentials cannot even connect.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from tests.conftest import unavailable

from .secure import (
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

if shutil.which("openssl") is None:
    unavailable("openssl not installed", "apt install openssl")

KEYS = "robot/bot"
# After the operator's command has gone through, how long a viewer's earlier commands get to
# show up if the ACL let them through (they were sent first, on an established link).
GRACE = 0.5


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    done = make_certs(d, "--name", "bot")
    assert done.returncode == 0, done.stderr
    shutil.copy(ZENOH_DIR / "users.example.txt", d / "users.txt")
    return d


@dataclass
class Robot:
    scheme: str
    port: int
    certs: Path
    work: Path
    cmd_vel: Inbox = field(default_factory=Inbox)
    config_queries: Inbox = field(default_factory=Inbox)

    def client_config(self, who: str, scheme: str | None = None) -> zenoh.Config:
        path = localized(f"{who}-{scheme or self.scheme}.json5", self.certs, self.work)
        return config(path, connect=f"tls/127.0.0.1:{self.port}")


@pytest.fixture(scope="module", params=["mtls", "usrpwd"])
def robot(request: pytest.FixtureRequest, certs: Path, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[Robot]:
    """The robot's side: subscribers and a queryable like robotd's, odom published at 20 Hz."""
    work = tmp_path_factory.mktemp(f"robot-{request.param}")
    r = Robot(request.param, free_port(), certs, work)
    cfg = config(localized(f"robot-{r.scheme}.json5", certs, work),
                 listen=f"tls/127.0.0.1:{r.port}")
    stop = threading.Event()

    def answer(query: zenoh.Query) -> None:
        r.config_queries.add(query.payload.to_string() if query.payload is not None else "")
        query.reply(query.key_expr, json.dumps({"gains": "live"}))

    s = zenoh.open(cfg)
    try:
        subs = [s.declare_subscriber(f"{KEYS}/cmd_vel", r.cmd_vel)]
        queryable = s.declare_queryable(f"{KEYS}/config", answer)
        token = s.liveliness().declare_token(f"{KEYS}/alive")
        odom = s.declare_publisher(f"{KEYS}/odom")

        def publish() -> None:
            k = 0
            while not stop.wait(0.05):
                odom.put(json.dumps({"k": k, "from": "robot"}))
                k += 1

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        yield r
        stop.set()
        t.join()
        token.undeclare()
        queryable.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        s.close()


def drive_until_arrived(client: zenoh.Session, robot: Robot, tag: str) -> None:
    """Publish cmd_vel tagged ``tag`` until the robot has it (declarations take a moment)."""
    def arrived() -> bool:
        client.put(f"{KEYS}/cmd_vel", json.dumps({"linear": 0.1, "angular": 0.0, "tag": tag}))
        return any(tag in p for p in robot.cmd_vel.items)
    wait_for(arrived, step=0.05)


def test_operator_cmd_vel_arrives(robot: Robot) -> None:
    with session(robot.client_config("operator")) as op:
        drive_until_arrived(op, robot, "operator-1")
    assert all(json.loads(p)["linear"] == 0.1 for p in robot.cmd_vel.items)


def test_viewer_reads_odom_but_its_cmd_vel_is_dropped(robot: Robot) -> None:
    odom = Inbox()
    with session(robot.client_config("viewer")) as viewer, \
            session(robot.client_config("operator")) as op:
        _sub = viewer.declare_subscriber(f"{KEYS}/odom", odom)
        wait_for(lambda: len(odom.items) >= 3)  # the viewer is connected and may watch
        for _ in range(10):
            viewer.put(f"{KEYS}/cmd_vel", json.dumps({"linear": 9.0, "angular": 0, "tag": "v"}))
            time.sleep(0.02)
        drive_until_arrived(op, robot, "operator-2")  # the robot's subscriber is listening
        time.sleep(GRACE)
    assert all(json.loads(p)["from"] == "robot" for p in odom.items)
    assert not [p for p in robot.cmd_vel.items if json.loads(p)["tag"] == "v"]


def test_viewer_cannot_fake_telemetry(robot: Robot) -> None:
    """A viewer may subscribe to odom, not publish it: others never see its samples."""
    seen = Inbox()
    with session(robot.client_config("operator")) as op, \
            session(robot.client_config("viewer")) as viewer:
        _sub = op.declare_subscriber(f"{KEYS}/odom", seen)
        wait_for(lambda: len(seen.items) >= 3)
        for _ in range(10):
            viewer.put(f"{KEYS}/odom", json.dumps({"k": -1, "from": "viewer"}))
            time.sleep(0.02)
        time.sleep(GRACE)
        n = len(seen.items)
        wait_for(lambda: len(seen.items) > n + 3)  # the robot's own odom still flows
    assert {json.loads(p)["from"] for p in seen.items} == {"robot"}


def test_config_queries_are_for_operators_only(robot: Robot) -> None:
    """A get on config with a payload changes gains: viewers get no answer, operators do."""
    with session(robot.client_config("viewer")) as viewer:
        replies = list(viewer.get(f"{KEYS}/config", payload='{"kp": 100}', timeout=1.0))
        assert [r for r in replies if r.ok is not None] == []
    assert robot.config_queries.items == []
    with session(robot.client_config("operator")) as op:
        def answered() -> list[zenoh.Reply]:
            return [r for r in op.get(f"{KEYS}/config", timeout=1.0) if r.ok is not None]
        got = wait_for(answered)
    assert json.loads(got[0].ok.payload.to_string()) == {"gains": "live"}
    assert robot.config_queries.items == [""]


def test_viewer_sees_the_robot_alive(robot: Robot) -> None:
    with session(robot.client_config("viewer")) as viewer:
        def alive() -> list[str]:
            return [str(r.ok.key_expr) for r in viewer.liveliness().get(f"{KEYS}/alive",
                                                                       timeout=1.0)
                    if r.ok is not None]
        assert wait_for(alive) == [f"{KEYS}/alive"]


def test_plain_tcp_is_not_served(robot: Robot) -> None:
    cfg = robot.client_config("operator")
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{robot.port}"]))
    assert cannot_open(cfg)


def test_client_without_credentials_cannot_connect(robot: Robot) -> None:
    """No client certificate (mTLS) or no user/password (usrpwd): the link is refused."""
    cfg = robot.client_config("operator")
    if robot.scheme == "mtls":
        cfg.insert_json5("transport/link/tls/connect_certificate", "null")
        cfg.insert_json5("transport/link/tls/connect_private_key", "null")
        cfg.insert_json5("transport/link/tls/enable_mtls", "false")
    else:
        cfg.insert_json5("transport/auth/usrpwd", '{"user": null, "password": null}')
    assert cannot_open(cfg)


def test_wrong_credentials_cannot_connect(robot: Robot, tmp_path: Path) -> None:
    """A certificate from another authority (same CN), or a wrong password, is refused."""
    cfg = robot.client_config("operator")
    if robot.scheme == "mtls":
        rogue = tmp_path / "rogue"
        assert make_certs(rogue, "--name", "bot").returncode == 0
        cfg.insert_json5("transport/link/tls/connect_certificate",
                         json.dumps(str(rogue / "operator.crt")))
        cfg.insert_json5("transport/link/tls/connect_private_key",
                         json.dumps(str(rogue / "operator.key")))
    else:
        cfg.insert_json5("transport/auth/usrpwd/password", '"guess"')
    assert cannot_open(cfg)


def test_client_refuses_a_robot_it_cannot_verify(robot: Robot, tmp_path: Path) -> None:
    """The client checks the robot too: trusting another CA, it does not connect."""
    other = tmp_path / "other"
    assert make_certs(other).returncode == 0
    cfg = robot.client_config("operator")
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(other / "ca.crt")))
    assert cannot_open(cfg)


def test_make_certs_names_and_signs(certs: Path) -> None:
    for name, cn in [("robot", "bot"), ("operator", "operator"), ("viewer", "viewer")]:
        subject = subprocess.run(
            ["openssl", "x509", "-in", str(certs / f"{name}.crt"), "-noout", "-subject"],
            capture_output=True, text=True, check=True).stdout
        assert subject.strip().endswith(f"CN = {cn}"), subject
        verify = subprocess.run(
            ["openssl", "verify", "-CAfile", str(certs / "ca.crt"), str(certs / f"{name}.crt")],
            capture_output=True, text=True, check=False)
        assert verify.returncode == 0, verify.stdout + verify.stderr
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0  # keys: owner only
    san = subprocess.run(["openssl", "x509", "-in", str(certs / "robot.crt"), "-noout", "-ext",
                          "subjectAltName"], capture_output=True, text=True, check=True).stdout
    assert "IP Address:127.0.0.1" in san
    assert "DNS:localhost" in san


def test_make_certs_adds_the_names_a_robot_is_reached_by(tmp_path: Path) -> None:
    assert make_certs(tmp_path, "--name", "rover", "--san", "DNS:rover.local").returncode == 0
    san = subprocess.run(["openssl", "x509", "-in", str(tmp_path / "robot.crt"), "-noout",
                          "-ext", "subjectAltName"], capture_output=True, text=True,
                         check=True).stdout
    assert "DNS:rover, DNS:localhost" in san
    assert "DNS:rover.local" in san


def test_make_certs_again_keeps_the_authority_and_adds_clients(tmp_path: Path) -> None:
    assert make_certs(tmp_path).returncode == 0
    ca = (tmp_path / "ca.crt").read_bytes()
    op = (tmp_path / "operator.crt").read_bytes()
    assert make_certs(tmp_path, clients=("operator", "alice")).returncode == 0
    assert (tmp_path / "ca.crt").read_bytes() == ca
    assert (tmp_path / "operator.crt").read_bytes() == op
    assert (tmp_path / "alice.crt").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--name", "bad name"], "bad robot name"),
        (["--days", "soon"], "--days must be a number"),
        (["--colour", "red"], "unknown option --colour"),
        (["--san", "DNS:bad name"], "--san wants DNS:name or IP:address items"),
        (["--san", "bot.local"], "--san wants DNS:name or IP:address items"),
    ],
)
def test_make_certs_rejects_bad_arguments(tmp_path: Path, args: list[str], message: str) -> None:
    done = make_certs(tmp_path / "out", *args)
    assert done.returncode == 2
    assert message in done.stderr
    assert not (tmp_path / "out").exists()


def test_make_certs_rejects_a_bad_client_name(tmp_path: Path) -> None:
    done = make_certs(tmp_path, clients=("../evil",))
    assert done.returncode == 2
    assert "bad client name '../evil'" in done.stderr
    assert not list(tmp_path.glob("*.crt"))


def test_make_certs_needs_a_directory() -> None:
    done = subprocess.run(["bash", str(ZENOH_DIR / "make-certs.sh")], capture_output=True,
                          text=True, check=False)
    assert done.returncode == 2
    assert "usage" in done.stderr
