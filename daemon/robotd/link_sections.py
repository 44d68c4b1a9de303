"""Settings sections of the robot's links: status period, serial port, simulated base, Zenoh
bus, MCAP logs and the ROS 2 bridge.

Declared and validated as every other section of :mod:`robotd.config` (strict, physical ranges,
the error names the field); kept here so that ``config.py`` stays one readable page.
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from robotd import sim_ranges
from robotd.protocol import messages as wire

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# ---------------------------------------------------------------- Zenoh endpoints

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "wss", "unixsock-stream", "unixpipe",
                      "serial", "vsock")
"""Zenoh 1.x link protocols; the installed build may lack some (opening then says so)."""
_HOST_PORT = frozenset({"tcp", "udp", "tls", "quic", "ws", "wss"})
_HOSTNAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*\.?")
_SOURCE_PATH = re.compile(r" at (?:/|[A-Za-z]:\\)[^ \n]*?\.rs:\d+\.?")
_SERDE = re.compile(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)')
_PEST_WHERE = re.compile(r"-->\s*(\d+):(\d+)")  # a JSON5 syntax error, over several lines
_PEST_NOTE = re.compile(r"^\s*= (.*)$", re.M)


def zenoh_error_text(exc: BaseException) -> str:
    """A Zenoh error on one line, without the Rust source path it ends with (``... at
    /root/.cargo/git/checkouts/.../lib.rs:62.``) and with a JSON5 error's line and column."""
    text = _SOURCE_PATH.sub("", str(exc)).strip()
    if m := _SERDE.search(text):
        return f"{m[1]} (at line {m[2]}, column {m[3]})"
    where, note = _PEST_WHERE.search(text), _PEST_NOTE.search(text)
    if where and note:
        return f"JSON5 syntax error: {note[1].strip()} (at line {where[1]}, column {where[2]})"
    return " ".join(text.split())


def check_endpoint(endpoint: str, *, listen: bool) -> str:
    """``endpoint`` if it is one Zenoh can open, else ValueError saying what is wrong.

    ``<proto>/<address>[?<metadata>][#<config>]``; for tcp, udp, tls, quic, ws and wss the
    address is ``host:port``: a name, an IPv4 address or a bracketed IPv6 one, port 1-65535.
    """
    if any(c.isspace() for c in endpoint):
        stripped = endpoint.strip()
        if stripped and not any(c.isspace() for c in stripped):
            raise ValueError("leading or trailing whitespace (a quoted TOML string keeps its "
                             f"spaces): give it as {stripped!r}")
        raise ValueError("has whitespace: an endpoint has none")
    locator, hashed, config = endpoint.partition("#")
    base, asked, metadata = locator.partition("?")
    proto, slash, address = base.partition("/")
    if not slash or not proto or not address:
        raise ValueError(f"not a Zenoh endpoint like {DEFAULT_ENDPOINT} "
                         "(<protocol>/<address>[?<metadata>][#<config>])")
    if proto not in ENDPOINT_PROTOCOLS:
        raise ValueError(f"unknown protocol {proto!r} (Zenoh's: {', '.join(ENDPOINT_PROTOCOLS)})")
    for sep, given, part, what in (("?", asked, metadata, "metadata"),
                                   ("#", hashed, config, "config")):
        if given and not all(k and eq for k, eq, _ in
                             (p.partition("=") for p in part.split(";"))):
            raise ValueError(f"the {what} after {sep!r} must be key=value pairs separated by ';'")
    if proto in _HOST_PORT:
        _check_host_port(proto, address, listen)
    return endpoint


def _check_host_port(proto: str, address: str, listen: bool) -> None:
    example = f"{proto}/127.0.0.1:7447"
    if address.startswith("["):
        host, closed, rest = address[1:].partition("]")
        if not closed:
            raise ValueError(f"'[' without ']' (an IPv6 address: {proto}/[::1]:7447)")
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ValueError(f"[{host}] is not an IPv6 address (e.g. {proto}/[::1]:7447)") from None
        colon, port = rest[:1], rest[1:]
        if rest and colon != ":":
            raise ValueError(f"after [{host}] comes :PORT (e.g. {proto}/[{host}]:7447)")
    else:
        host, colon, port = address.rpartition(":")
        if colon and ":" in host:
            raise ValueError(f"an IPv6 address goes in brackets: {proto}/[{host}]:{port}")
        if not colon:
            host = address
        if not host:
            raise ValueError(f"no host before the port (e.g. {example})")
        if re.fullmatch(r"[0-9.]+", host):
            try:
                ipaddress.IPv4Address(host)
            except ValueError:
                raise ValueError(f"{host!r} is not an IPv4 address") from None
        elif not _HOSTNAME.fullmatch(host):
            raise ValueError(f"{host!r} is not a host name or an IP address (e.g. {example})")
    if not colon:
        raise ValueError(f"no port: a {proto} endpoint is {proto}/HOST:PORT (e.g. {example})")
    if not re.fullmatch(r"[0-9]+", port):
        raise ValueError(f"port {port!r} is not a number 1-65535")
    if int(port) > 65535:
        raise ValueError(f"port {int(port)} is beyond 65535: give a port 1-65535")
    if int(port) == 0:
        raise ValueError(
            "port 0 (any free port) cannot be used: Zenoh does not tell which port it bound, "
            f"so nothing could be told where to connect; give a port 1-65535 (e.g. {example})"
            if listen else "port 0 is no port to connect to: give a port 1-65535")


ListenEndpoint = Annotated[str, AfterValidator(lambda e: check_endpoint(e, listen=True))]
ConnectEndpoint = Annotated[str, AfterValidator(lambda e: check_endpoint(e, listen=False))]


class StatusSettings(BaseModel):
    model_config = _STRICT
    period: float = Field(
        default=1.0, ge=0.1, le=60.0,
        description="status publication, s (a status costs about 0.5 ms of CPU: at most ten "
        "a second; 1e-6 had held a core)",
    )


class SerialSettings(BaseModel):
    model_config = _STRICT
    port: str = Field(default="/dev/ttyACM0", min_length=1, description="serial device")
    baud: int = Field(default=115200, ge=300, le=4_000_000,
                      description="baud rate (the protocol and the firmware: 115200)")
    reconnect_interval: float = Field(
        default=0.5, gt=0.0, le=60.0,
        description="s at most between attempts to reopen the port (from 0.1 s, doubling)"
    )
    # The ranges are the protocol's (the firmware answers BAD_VALUE outside them): taken from
    # the protocol module so a value the device refuses never gets past start-up.
    telemetry_period_ms: int = Field(
        default=wire.DEFAULT_TELEMETRY_PERIOD_MS,
        ge=wire.TELEMETRY_PERIOD_MS_RANGE[0],
        le=wire.TELEMETRY_PERIOD_MS_RANGE[1],
        description="asked of the firmware at connect (Configure)",
    )
    watchdog_ms: int = Field(
        default=wire.DEFAULT_WATCHDOG_MS,
        ge=wire.WATCHDOG_MS_RANGE[0],
        le=wire.WATCHDOG_MS_RANGE[1],
        description="firmware zeroes PWM after this without command",
    )
    telemetry_batches: bool = Field(
        default=True,
        description="ask firmware >= 1.1 for one TelemetryBatch per control period (every "
        "sample in one frame); older firmware sends one Telemetry per sample",
    )
    # The floor is what the wire needs at the firmware's 115200 baud (docs/link.md): the
    # largest frame, a TelemetryBatch of 8 samples (68 bytes: 5.9 ms), plus the MotorCommand's
    # latency, tick to its last byte at the device (3.5 ms on the HIL, 0.9 ms of it the
    # 10 bytes' wire time): 9.4 ms, a whole 10. Below it a frame comes after its tick by
    # construction, and each tick runs on the previous period's samples (1 ms: 98 ms old).
    batch_lead_ms: int = Field(
        default=25, ge=10, le=50,
        description="the batch is started this long before the next MotorCommand is due: "
        "room for the command's latency, the frame's up to 5.9 ms on the wire and a late "
        "tick (at least 10: what the wire needs; 10 itself is marginal on a real UART)",
    )


class SimSettings(BaseModel):
    """The simulated base used with ``--sim`` (geometry comes from ``controller``)."""

    model_config = _STRICT
    encoder_noise: float = Field(default=0.0, ge=sim_ranges.ENCODER_NOISE.low,
                                 le=sim_ranges.ENCODER_NOISE.high,
                                 description="count noise std-dev per sample, counts")
    seed: int = Field(default=0, description="seed of noise and byte faults")
    telemetry_batches: bool = Field(
        default=True, description="the simulated firmware offers batches (false: as 1.0.0)"
    )
    corrupt: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of bytes corrupted")
    drop: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of bytes dropped")
    link_path: str | None = Field(
        default=None, min_length=1, pattern=r"\S",
        description="stable symlink to the sim's pty; unset: a temporary directory",
    )
    # The true robot, where it differs from what the controller is configured with
    # (calibration and wiring faults to find with `robotctl calibrate` / `robotctl check`).
    radius_left: float | None = Field(
        default=None, ge=sim_ranges.TRUE_RADIUS.low, le=sim_ranges.TRUE_RADIUS.high,
        description="true left wheel radius, m; unset: geometry"
    )
    radius_right: float | None = Field(
        default=None, ge=sim_ranges.TRUE_RADIUS.low, le=sim_ranges.TRUE_RADIUS.high,
        description="true right wheel radius, m; unset: geometry"
    )
    track: float | None = Field(
        default=None, ge=sim_ranges.TRUE_TRACK.low, le=sim_ranges.TRUE_TRACK.high,
        description="true track, m; unset: geometry"
    )
    motor_gain_left: float = Field(
        default=1.0, ge=sim_ranges.MOTOR_GAIN_FACTOR.low, le=sim_ranges.MOTOR_GAIN_FACTOR.high,
        description="left motor speed per PWM, x the nominal motor"
    )
    motor_gain_right: float = Field(
        default=1.0, ge=sim_ranges.MOTOR_GAIN_FACTOR.low, le=sim_ranges.MOTOR_GAIN_FACTOR.high,
        description="right motor speed per PWM, x the nominal motor"
    )
    swap_motors: bool = Field(default=False, description="motors on each other's connectors")
    swap_encoders: bool = Field(default=False, description="encoders on each other's connectors")
    invert_motor_left: bool = Field(default=False, description="left motor leads reversed")
    invert_motor_right: bool = Field(default=False, description="right motor leads reversed")
    invert_encoder_left: bool = Field(default=False, description="left encoder A/B reversed")
    invert_encoder_right: bool = Field(default=False, description="right encoder A/B reversed")
    dead_encoder_left: bool = Field(default=False, description="left encoder gives no pulses")
    dead_encoder_right: bool = Field(default=False, description="right encoder gives no pulses")


class ZenohSettings(BaseModel):
    """Zenoh connectivity. Default: a peer listening on loopback only, no multicast scouting.

    With ``config_file`` the file is the base and only keys given here explicitly (or by
    ``--listen``/``--connect``) are applied on top of it.
    """

    model_config = _STRICT
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[ListenEndpoint, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[ConnectEndpoint, ...] = ()
    config_file: str | None = Field(default=None, description="Zenoh JSON5 config file")
    multicast_scouting: bool = False
    gossip_scouting: bool = True

    @field_validator("listen")
    @classmethod
    def _listen_once(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        seen: dict[str, int] = {}
        for i, endpoint in enumerate(value):
            where = endpoint.split("#", 1)[0].split("?", 1)[0]
            if where in seen:
                raise ValueError(
                    f"{where} is listed twice (items {seen[where]} and {i}): the second "
                    "listener would find the port taken by the first; list it once")
            seen[where] = i
        return value

    @field_validator("config_file")
    @classmethod
    def _config_file(cls, value: str | None) -> str | None:
        if value is None:
            return value
        path = Path(value)
        if not path.exists():
            raise ValueError("no such file")
        if path.is_dir():
            raise ValueError("is a directory, not a Zenoh config file")
        import zenoh  # only here: the pure modules import this one, and most runs need no file

        try:
            zenoh.Config.from_file(value)
        except zenoh.ZError as exc:
            raise ValueError(f"not a valid Zenoh config: {zenoh_error_text(exc)}") from None
        return value

    @property
    def mode_set(self) -> bool:
        return "mode" in self.model_fields_set

    @property
    def listen_set(self) -> bool:
        return "listen" in self.model_fields_set

    @property
    def connect_set(self) -> bool:
        return "connect" in self.model_fields_set


_ROS_NAME = r"^[A-Za-z_][A-Za-z0-9_]*$"
_ROS_NAMESPACE = r"^(/[A-Za-z_][A-Za-z0-9_]*)*$"
_DIAGONAL = tuple[float, float, float, float, float, float]


class LogSettings(BaseModel):
    model_config = _STRICT
    enabled: bool = True
    dir: str = Field(default="logs", min_length=1, description="MCAP directory")
    rotate_seconds: float = Field(default=600.0, ge=1.0, le=86400.0,
                                  description="new file after this, s (1 s to a day)")
    rotate_bytes: int = Field(default=256 * 2**20, ge=2**20, le=4 * 2**30,
                              description="new file after this size (1 MiB to 4 GiB)")
    flush_seconds: float = Field(
        default=1.0, ge=0.05, le=10.0,
        description="flush + fsync period, s: what a crash loses at most (below 0.05 s the "
        "writer fsyncs without pause: 133,703 in 13 s at 1e-9)")
    queue_size: int = Field(default=10000, ge=100, le=1_000_000,
                            description="records buffered before drops (4 a tick)")
    retry_seconds: float = Field(default=30.0, ge=0.1, le=3600.0,
                                 description="logging off (disk full...): try again after this, s")
    max_total_bytes: int = Field(
        default=2 * 2**30, ge=2**20,
        description="all logs together at most this; oldest deleted (at least 1 MiB: 1 byte "
        "had deleted every finished log at every check)")
    min_free_bytes: int = Field(default=512 * 2**20, ge=0,
                                description="keep this free on the disk; oldest logs deleted")
    profile: Literal["json", "ros2"] = Field(
        default="json", description="json: robotd's; ros2: CDR + ros2msg as rosbag2 writes"
    )
    message_index: bool = Field(
        default=False,
        description="also write MCAP message indexes (16 B per record; only some older "
        "readers need them); the ros2 profile always writes them",
    )


class Ros2Settings(BaseModel):
    """The ROS 2 bridge (rmw_zenoh wire format, its own client session to the router)."""

    model_config = _STRICT
    enabled: bool = False
    router: str = Field(default=DEFAULT_ENDPOINT, description="the rmw_zenohd endpoint")
    domain_id: int = Field(default=0, ge=0, le=232, description="ROS_DOMAIN_ID")
    namespace: str = Field(default="", pattern=_ROS_NAMESPACE, description='"" or "/bot1"')
    node_name: str = Field(default="robotd", pattern=_ROS_NAME, max_length=64)
    frame_prefix: str = Field(
        default="", pattern=r"^([A-Za-z0-9_]+/)*$", description='e.g. "bot1/" -> bot1/odom'
    )
    pose_covariance: _DIAGONAL = Field(
        default=(1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2),
        description="odom pose variances x, y, z, roll, pitch, yaw (diagonal)",
    )
    twist_covariance: _DIAGONAL = Field(
        default=(1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2),
        description="odom twist variances vx, vy, vz, wx, wy, wz (diagonal)",
    )
    cmd_vel_type: Literal["Twist", "TwistStamped"] = "Twist"
    max_command_age: float = Field(
        default=0.5, gt=0.0, le=10.0, description="a TwistStamped older than this is dropped, s"
    )
    max_rate: float = Field(
        default=100.0, gt=0.0, le=10000.0, description="samples/s per subscription, beyond: drop"
    )

    @field_validator("router")
    @classmethod
    def _router(cls, value: str) -> str:
        return check_endpoint(value, listen=False)

    @field_validator("pose_covariance", "twist_covariance")
    @classmethod
    def _variances(cls, value: _DIAGONAL) -> _DIAGONAL:
        if any(v < 0.0 for v in value):
            raise ValueError("variances must be >= 0")
        return value
