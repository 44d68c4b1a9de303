"""Settings sections of the robot's links: status period, serial port, simulated base, Zenoh
bus, MCAP logs and the ROS 2 bridge.

Declared and validated as every other section of :mod:`robotd.config` (strict, physical ranges,
the error names the field); kept here so that ``config.py`` stays one readable page.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from robotd.protocol import messages as wire

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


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
    batch_lead_ms: int = Field(
        default=25, ge=1, le=50,
        description="the batch is started this long before the next MotorCommand is due: "
        "room for the command's latency, the frame's 5 ms on the wire and a late tick",
    )


class SimSettings(BaseModel):
    """The simulated base used with ``--sim`` (geometry comes from ``controller``)."""

    model_config = _STRICT
    encoder_noise: float = Field(default=0.0, ge=0.0, le=100.0,
                                 description="count noise std-dev per sample, counts")
    seed: int = Field(default=0, description="seed of noise and byte faults")
    telemetry_batches: bool = Field(
        default=True, description="the simulated firmware offers batches (false: as 1.0.0)"
    )
    corrupt: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of bytes corrupted")
    drop: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of bytes dropped")
    link_path: str | None = Field(
        default=None,
        description="stable symlink to the sim's pty; unset: a temporary directory",
    )
    # The true robot, where it differs from what the controller is configured with
    # (calibration and wiring faults to find with `robotctl calibrate` / `robotctl check`).
    radius_left: float | None = Field(
        default=None, ge=0.005, le=0.5, description="true left wheel radius, m; unset: geometry"
    )
    radius_right: float | None = Field(
        default=None, ge=0.005, le=0.5, description="true right wheel radius, m; unset: geometry"
    )
    track: float | None = Field(
        default=None, ge=0.02, le=2.0, description="true track, m; unset: geometry"
    )
    motor_gain_left: float = Field(
        default=1.0, ge=0.5, le=2.0, description="left motor speed per PWM, x the nominal motor"
    )
    motor_gain_right: float = Field(
        default=1.0, ge=0.5, le=2.0, description="right motor speed per PWM, x the nominal motor"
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
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    config_file: str | None = Field(default=None, description="Zenoh JSON5 config file")
    multicast_scouting: bool = False
    gossip_scouting: bool = True

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for endpoint in value:
            proto, sep, rest = endpoint.partition("/")
            if not sep or not proto or not rest:
                raise ValueError(f"{endpoint!r} is not a Zenoh endpoint like {DEFAULT_ENDPOINT}")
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
        return ZenohSettings._endpoints((value,))[0]

    @field_validator("pose_covariance", "twist_covariance")
    @classmethod
    def _variances(cls, value: _DIAGONAL) -> _DIAGONAL:
        if any(v < 0.0 for v in value):
            raise ValueError("variances must be >= 0")
        return value
