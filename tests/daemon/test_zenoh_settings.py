"""Zenoh settings: an endpoint or config file that cannot work is a config error (exit 2, the
field named) before any session is opened; what Zenoh itself still refuses is exit 2 too.

Each bad form here had been exit 1 (systemd restarting it every 5 s for ever) with a Rust
message ("invalid socket address at /root/.cargo/git/checkouts/.../lib.rs:62."), or, for a
connect endpoint, a daemon that ran and said nothing.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from robotd.bus import zenoh_config
from robotd.config import ConfigError, load_settings
from robotd.link_sections import ZenohSettings, check_endpoint, zenoh_error_text
from robotd.main import main
from robotd.startup import bus_open_failure, drive_endpoint

from .helpers import free_port

BAD_LISTEN = [
    ("tcp/127.0.0.1", r"no port: a tcp endpoint is tcp/HOST:PORT"),
    ("tcp/127.0.0.1:99999", r"port 99999 is beyond 65535"),
    ("foo/bar", r"unknown protocol 'foo'"),
    ("udp/127.0.0.1:abc", r"port 'abc' is not a number 1-65535"),
    (" tcp/127.0.0.1:1234", r"leading or trailing whitespace .*give it as 'tcp/127\.0\.0\.1:1234'"),
    ("tcp/127.0.0.1:1234 ", r"leading or trailing whitespace"),
    ("tcp/127.0.0.1:0", r"port 0 \(any free port\) cannot be used"),
    ("tcp/::1:7447", r"an IPv6 address goes in brackets: tcp/\[::1\]:7447"),
    ("tcp/[::1]", r"no port"),
    ("tcp/[::1", r"'\[' without '\]'"),
    ("tcp/[nope]:7447", r"\[nope\] is not an IPv6 address"),
    ("tcp/[::1]x:7447", r"after \[::1\] comes :PORT"),
    ("tcp/300.0.0.1:7447", r"'300\.0\.0\.1' is not an IPv4 address"),
    ("tcp/:7447", r"no host before the port"),
    ("tcp/bad!host:7447", r"'bad!host' is not a host name"),
    ("tcp/127.0.0.1:7447?", r"the metadata after '\?' must be key=value"),
    ("tcp/127.0.0.1:7447#so_sndbuf", r"the config after '#' must be key=value"),
    ("127.0.0.1:7447", r"not a Zenoh endpoint like tcp/127\.0\.0\.1:7447"),
    ("TCP/127.0.0.1:7447", r"unknown protocol 'TCP'"),
]

GOOD = [
    "tcp/127.0.0.1:7447",
    "tcp/0.0.0.0:7447",
    "tcp/[::1]:7447",
    "tcp/[::]:7447",
    "udp/[fe80::1%lo]:7447",
    "tcp/localhost:7447",
    "tcp/robot-1.local:7447",
    "quic/192.168.1.10:7447",
    "tls/robot.example.org:7447",
    "ws/127.0.0.1:8000",
    "unixsock-stream//tmp/robotd.sock",
    "serial//dev/ttyUSB0#baudrate=115200",
    "vsock/VMADDR_CID_ANY:7447",
    "tcp/127.0.0.1:7447?iface=lo#so_sndbuf=65000;so_rcvbuf=65000",
    "tcp/127.0.0.1:65535",
    "tcp/127.0.0.1:1",
]


@pytest.mark.parametrize(("endpoint", "expected"), BAD_LISTEN)
def test_a_listen_endpoint_that_cannot_work_is_refused_naming_the_field(
        endpoint: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(None, {("zenoh", "listen"): ["tcp/127.0.0.1:7447", endpoint]})
    message = str(info.value)
    assert re.search(r"zenoh\.listen\.1: " + expected, message), message
    assert "(from --listen)" in message and ".rs:" not in message


@pytest.mark.parametrize(("endpoint", "expected"), [
    ("tcp/127.0.0.1:99999", r"port 99999 is beyond 65535"),
    ("tcp/127.0.0.1", r"no port"),
    ("tcp/127.0.0.1:0", r"port 0 is no port to connect to"),
    ("foo/bar", r"unknown protocol"),
])
def test_a_connect_endpoint_that_cannot_work_is_refused(endpoint: str, expected: str) -> None:
    """A peer with such a connect endpoint had run, connected to nothing and said nothing."""
    with pytest.raises(ConfigError, match=r"zenoh\.connect\.0: " + expected + r".*--connect"):
        load_settings(None, {("zenoh", "connect"): [endpoint]})


def test_the_ros2_router_is_checked_as_a_connect_endpoint() -> None:
    with pytest.raises(ConfigError, match=r"ros2\.router: no port"):
        load_settings(None, {("ros2", "router"): "tcp/10.0.0.5"})


@pytest.mark.parametrize("endpoint", GOOD)
def test_good_endpoints_are_accepted(endpoint: str) -> None:
    s = load_settings(None, {("zenoh", "listen"): [endpoint], ("zenoh", "connect"): [endpoint]})
    assert s.zenoh.listen == s.zenoh.connect == (endpoint,)
    assert check_endpoint(endpoint, listen=True) == endpoint


def test_the_good_forms_are_ones_zenoh_parses() -> None:
    """Every accepted form is one Zenoh's own config takes (its syntax, not its links)."""
    cfg = zenoh.Config()
    cfg.insert_json5("listen/endpoints", json.dumps(GOOD))
    assert len(json.loads(cfg.get_json("listen/endpoints"))) == len(GOOD)  # keys sorted


def test_the_same_listen_endpoint_twice_is_refused_as_such() -> None:
    """It had been exit 2 blaming "another robotd or a Zenoh router holds that port"."""
    flags = {("zenoh", "listen"): ["tcp/127.0.0.1:7447", "udp/127.0.0.1:7447",
                                   "tcp/127.0.0.1:7447?iface=lo"]}
    with pytest.raises(ConfigError, match=r"zenoh\.listen: tcp/127\.0\.0\.1:7447 is listed "
                                          r"twice \(items 0 and 2\).*\(from --listen\)"):
        load_settings(None, flags)
    # the same port over another protocol is another socket
    load_settings(None, {("zenoh", "listen"): ["tcp/127.0.0.1:7447", "udp/127.0.0.1:7447"]})


def test_bad_endpoints_in_a_file_exit_2_naming_file_and_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "robotd.toml"
    cfg.write_text('[zenoh]\nlisten = ["tcp/127.0.0.1:7447", " tcp/127.0.0.1:1234"]\n')
    assert main(["--config", str(cfg), "--sim"]) == 2
    err = capsys.readouterr().err
    assert f"{cfg}: zenoh.listen.1: leading or trailing whitespace" in err, err


@pytest.mark.parametrize(("text", "expected"), [
    (None, r"zenoh\.config_file: no such file \(got '.*missing\.json5'\)"),
    ("{mode: 'peer',, }",
     r"zenoh\.config_file: not a valid Zenoh config: JSON5 syntax error: expected identifier "
     r"or string \(at line 1, column 15\)"),
    ("{mode: 'sometimes'}", r"zenoh\.config_file: not a valid Zenoh config: unknown variant "
                            r"`sometimes`.*\(at line 1, column 8\)"),
])
def test_a_zenoh_config_file_that_cannot_be_read_is_a_config_error(
        tmp_path: Path, text: str | None, expected: str) -> None:
    path = tmp_path / "missing.json5"
    if text is not None:
        path = tmp_path / "z.json5"
        path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_settings(None, {("zenoh", "config_file"): str(path)})
    message = str(info.value)
    assert re.search(expected, message), message
    assert "(from --zenoh-config)" in message and ".rs:" not in message and "\n" not in message
    with pytest.raises(ConfigError, match=r"zenoh\.config_file: is a directory"):
        load_settings(None, {("zenoh", "config_file"): str(tmp_path)})


def test_a_good_zenoh_config_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:7447"]}}')
    assert load_settings(None, {("zenoh", "config_file"): str(path)}).zenoh.config_file == \
        str(path)


def _open_error(tmp_path: Path, file_text: str) -> Exception:
    path = tmp_path / "z.json5"
    path.write_text(file_text)
    try:
        zenoh.open(zenoh_config(ZenohSettings(config_file=str(path)))).close()
    except zenoh.ZError as exc:
        return exc
    raise AssertionError("the session opened")


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1", "tcp/127.0.0.1:99999", "wss/127.0.0.1:1"])
def test_what_zenoh_refuses_in_a_config_files_endpoints_is_ours(
        tmp_path: Path, endpoint: str) -> None:
    """A Zenoh config file's endpoints are Zenoh's to check: its refusal is still the settings'
    fault (exit 2), not a failure that a restart mends."""
    exc = _open_error(tmp_path, json.dumps({"listen": {"endpoints": [endpoint]},
                                            "scouting": {"multicast": {"enabled": False}}}))
    hint, ours = bus_open_failure(exc, "bot")
    assert ours, (exc, hint)
    assert "PROTOCOL/HOST:PORT" in hint and "holds that port" not in hint
    assert ".rs:" in str(exc) and ".rs:" not in zenoh_error_text(exc)  # shown without it


def test_zenoh_error_text_strips_the_rust_source_path() -> None:
    exc = zenoh.ZError("invalid socket address at /root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e"
                       "/cc83980/io/zenoh-link-commons/src/lib.rs:62.")
    assert zenoh_error_text(exc) == "invalid socket address"
    assert bus_open_failure(exc, "bot")[1]
    other = zenoh.ZError("failed to lookup address information: Temporary failure in name "
                         "resolution at /root/.cargo/x/src/lib.rs:1.")
    assert not bus_open_failure(other, "bot")[1]  # DNS at boot: a restart may mend it


def test_the_banner_endpoint_is_one_a_client_can_reach() -> None:
    assert drive_endpoint(ZenohSettings()) == "tcp/127.0.0.1:7447"
    assert drive_endpoint(ZenohSettings(listen=("udp/127.0.0.1:1", "tcp/[::1]:2"))) == \
        "tcp/[::1]:2"
    # not the default tcp/127.0.0.1:7447, where nothing listens
    assert drive_endpoint(ZenohSettings(listen=("unixsock-stream//tmp/r.sock",))) == \
        "unixsock-stream//tmp/r.sock"
    assert drive_endpoint(ZenohSettings(listen=(), connect=("tcp/10.0.0.5:7447",))) == \
        "tcp/10.0.0.5:7447"
    # a client listens on nothing: it is reached through its router
    client = ZenohSettings(mode="client", connect=("tcp/10.0.0.5:7447",))
    assert drive_endpoint(client) == "tcp/10.0.0.5:7447"


def _robotd(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robotd", "--sim", "--log-dir", str(tmp_path / "logs"), *args],
        capture_output=True, text=True, timeout=60,
    )


def test_robotd_with_a_listen_endpoint_without_port_exits_2_naming_it(tmp_path: Path) -> None:
    proc = _robotd(tmp_path, "--listen", "tcp/127.0.0.1")
    assert proc.returncode == 2, proc.stderr
    assert "config error: command line: zenoh.listen.0: no port" in proc.stderr
    assert ".cargo" not in proc.stderr and "Traceback" not in proc.stderr


def test_robotd_with_a_zenoh_file_endpoint_zenoh_refuses_exits_2(tmp_path: Path) -> None:
    """Past validation (the file's endpoints are Zenoh's): still exit 2, no restart loop."""
    zfile = tmp_path / "z.json5"
    zfile.write_text('{listen: {endpoints: ["tcp/127.0.0.1"]}, '
                     "scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}")
    proc = _robotd(tmp_path, "--zenoh-config", str(zfile),
                   "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert proc.returncode == 2, proc.stderr
    assert "cannot open the Zenoh session" in proc.stderr
    assert "PROTOCOL/HOST:PORT" in proc.stderr and "event started" not in proc.stderr
