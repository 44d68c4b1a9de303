"""Daemon settings: pydantic models loaded from TOML, overridden by command-line flags.

Precedence: flags > file > defaults. Everything is validated in one place (the controller's own
parameter models are embedded, not copied), and a bad file or value stops start-up with a
:class:`ConfigError` whose text names the file, the dotted field path and what is wrong; the
service turns that into exit code 2.

TOML has no null: an optional setting is "unset" by leaving it out (``deploy/robotd.toml``
shows every key, optional ones commented out).
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
)

from robotd.core.params import ControllerParams
from robotd.protocol import messages as wire
from robotd.sections import FoxgloveSettings, SafetySettings, WebSettings

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

TUNABLE_SECTIONS: frozenset[str] = frozenset(
    {"pid_left", "pid_right", "limits", "goal", "cmd_timeout", "max_wheel_speed",
     "standstill_speed", "geometry"}
)
"""Keys of ``controller`` the ``config`` queryable may change at run time (gains, limits and
the geometry that check and calibrate correct: the odometry keeps its pose). Period, pwm_max
and telemetry_timeout need a restart."""


class StatusSettings(BaseModel):
    model_config = _STRICT
    period: float = Field(default=1.0, gt=0.0, le=60.0, description="status publication, s")


class SerialSettings(BaseModel):
    model_config = _STRICT
    port: str = Field(default="/dev/ttyACM0", min_length=1, description="serial device")
    baud: int = Field(default=115200, gt=0, description="baud rate (protocol: 115200)")
    reconnect_interval: float = Field(
        default=0.5, gt=0.0, le=60.0, description="s between attempts to reopen the port"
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


class SimSettings(BaseModel):
    """The simulated base used with ``--sim`` (geometry comes from ``controller``)."""

    model_config = _STRICT
    encoder_noise: float = Field(default=0.0, ge=0.0, description="edge jitter std-dev, counts")
    seed: int = Field(default=0, description="seed of noise and byte faults")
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
    rotate_seconds: float = Field(default=600.0, gt=0.0, description="new file after this, s")
    rotate_bytes: int = Field(default=256 * 2**20, gt=0, description="new file after this size")
    flush_seconds: float = Field(default=1.0, gt=0.0, description="flush + fsync period, s")
    queue_size: int = Field(default=10000, gt=0, description="records buffered before drops")
    retry_seconds: float = Field(default=30.0, gt=0.0, le=3600.0,
                                 description="logging off (disk full...): try again after this, s")
    max_total_bytes: int = Field(default=2 * 2**30, gt=0,
                                 description="all logs together at most this; oldest deleted")
    min_free_bytes: int = Field(default=512 * 2**20, ge=0,
                                description="keep this free on the disk; oldest logs deleted")
    profile: Literal["json", "ros2"] = Field(
        default="json", description="json: robotd's; ros2: CDR + ros2msg as rosbag2 writes"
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


class Settings(BaseModel):
    """Everything the daemon reads at start-up."""

    model_config = _STRICT
    name: str = Field(
        default="bot",
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_-]+$",
        description="robot name: key prefix robot/<name>/",
    )
    sim: bool = Field(default=False, description="run against the simulated base (--sim)")
    controller: ControllerParams = ControllerParams()
    """Geometry, PIDs, limits, goal law, control period and cmd_vel deadman (robotd.core)."""
    status: StatusSettings = StatusSettings()
    serial: SerialSettings = SerialSettings()
    simulation: SimSettings = SimSettings()
    zenoh: ZenohSettings = ZenohSettings()
    log: LogSettings = LogSettings()
    safety: SafetySettings = SafetySettings()
    web: WebSettings = WebSettings()
    foxglove: FoxgloveSettings = FoxgloveSettings()
    ros2: Ros2Settings = Ros2Settings()


class ConfigError(Exception):
    """A bad config file or value; the text is meant for the user as is."""


# ---------------------------------------------------------------- flags


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """robotd's command line flags (docs/daemon.md, "Configuration")."""
    parser.add_argument("--config", metavar="FILE", help="TOML settings file")
    parser.add_argument(
        "--sim", action="store_true", default=None, help="drive the simulated base on a pty"
    )
    parser.add_argument("--port", metavar="DEVICE", help="serial device (default /dev/ttyACM0)")
    parser.add_argument("--name", metavar="NAME", help="robot name (keys robot/<name>/...)")
    parser.add_argument("--log-dir", metavar="DIR", help="MCAP log directory")
    parser.add_argument(
        "--listen", metavar="ENDPOINT", action="append", help="Zenoh listen endpoint; repeatable"
    )
    parser.add_argument(
        "--connect", metavar="ENDPOINT", action="append", help="Zenoh endpoint to connect to"
    )
    parser.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")
    parser.add_argument("--period", metavar="SECONDS", type=float, help="control period, s")
    parser.add_argument("--web", metavar="[HOST:]PORT",
                        help="serve the web console there (default host 127.0.0.1)")
    parser.add_argument(
        "--foxglove", metavar="[HOST:]PORT",
        help="serve Foxglove on this address (default host 127.0.0.1); sets [foxglove]",
    )
    parser.add_argument(
        "--ros2", metavar="ROUTER", nargs="?", const="",
        help="appear on a ROS 2 graph through rmw_zenoh (router endpoint, default [ros2] router)",
    )


_FLAG_PATHS: dict[str, tuple[str, ...]] = {
    "sim": ("sim",),
    "port": ("serial", "port"),
    "name": ("name",),
    "log_dir": ("log", "dir"),
    "listen": ("zenoh", "listen"),
    "connect": ("zenoh", "connect"),
    "zenoh_config": ("zenoh", "config_file"),
    "period": ("controller", "period"),
    "web": ("web", "listen"),
    "foxglove": ("foxglove", "listen"),
}


def flag_overrides(args: argparse.Namespace) -> dict[tuple[str, ...], Any]:
    """Dotted path -> value for each flag actually given."""
    out: dict[tuple[str, ...], Any] = {}
    for attr, path in _FLAG_PATHS.items():
        value = getattr(args, attr, None)
        if value is not None:
            out[path] = list(value) if isinstance(value, list) else value
    if getattr(args, "web", None) is not None:
        out[("web", "enabled")] = True
    if getattr(args, "foxglove", None) is not None:
        out[("foxglove", "enabled")] = True
    if getattr(args, "ros2", None) is not None:
        out[("ros2", "enabled")] = True
        if args.ros2:
            out[("ros2", "router")] = args.ros2
    return out


# ---------------------------------------------------------------- loading


def _walk(data: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    if isinstance(data, Mapping):
        for key, value in data.items():
            yield from _walk(value, (*path, str(key)))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _walk(value, (*path, str(i)))
    else:
        yield path, data


def _check_values(data: Mapping[str, Any], source: str) -> None:
    for path, value in _walk(data):
        where = ".".join(path)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{source}: {where}: must be a finite number, got {value!r}")
        if not isinstance(value, str | int | float | bool | type(None)):
            raise ConfigError(
                f"{source}: {where}: unsupported value type {type(value).__name__} ({value!r})"
            )


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a config file") from None
    except PermissionError:
        raise ConfigError(f"{p}: permission denied") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text: {exc}") from None
    _check_values(data, str(p))
    return data


def _set_path(data: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node = data
    for key in path[:-1]:
        child = node.get(key)
        if not isinstance(child, dict):
            child = {}
            node[key] = child
        node = child
    node[path[-1]] = value


def validate(
    data: Mapping[str, Any], source: str, flags: Mapping[tuple[str, ...], Any]
) -> Settings:
    """Settings from plain data, or ConfigError naming the source, the field and the problem.

    Validated in JSON mode, strictly: TOML's types must match (no "1" for 1), while enums and
    numbers are read as a JSON reader would (an int is accepted for a float).
    """
    _check_values(data, source)
    try:
        settings = Settings.model_validate_json(json.dumps(data, allow_nan=False), strict=True)
    except ValidationError as exc:
        problems = []
        for err in exc.errors(include_url=False):
            loc = tuple(str(p) for p in err["loc"])
            where = ".".join(loc) or "(top level)"
            origin = next(
                (f" (from --{k.replace('_', '-')})" for k, p in _FLAG_PATHS.items()
                 if p in flags and loc[: len(p)] == p),
                "",
            )
            got = err.get("input")
            shown = f" (got {got!r})" if not isinstance(got, dict | list) else ""
            if err["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
                problems.append(f"{where}: unknown key{origin}")
            else:
                problems.append(f"{where}: {err['msg']}{shown}{origin}")
        raise ConfigError(f"{source}: " + "; ".join(problems)) from None
    # Dataclass sections (the core's limiter, go-to params) ignore unknown keys: catch typos.
    unknown = unknown_keys(data, settings.model_dump(mode="json"))
    if unknown:
        raise ConfigError(f"{source}: " + "; ".join(f"{u}: unknown key" for u in unknown))
    return settings


def unknown_keys(given: Any, known: Any, path: tuple[str, ...] = ()) -> list[str]:
    """Dotted paths present in ``given`` but absent from ``known`` (a model dump)."""
    if not isinstance(given, Mapping) or not isinstance(known, Mapping):
        return []
    out = []
    for key, value in given.items():
        if key not in known:
            out.append(".".join((*path, str(key))))
        else:
            out.extend(unknown_keys(value, known[key], (*path, str(key))))
    return out


def load_settings(
    config_file: str | Path | None = None,
    flags: Mapping[tuple[str, ...], Any] | None = None,
) -> Settings:
    """Defaults, then the TOML file, then the flags."""
    flags = dict(flags or {})
    data = read_toml(config_file) if config_file is not None else {}
    for path, value in flags.items():
        _set_path(data, path, value)
    source = str(config_file) if config_file is not None else "command line"
    return validate(data, source, flags)


def settings_from_args(args: argparse.Namespace) -> Settings:
    return load_settings(args.config, flag_overrides(args))


# ---------------------------------------------------------------- output


def as_plain(settings: Settings) -> dict[str, Any]:
    """JSON-able dict (None for unset optional values)."""
    return settings.model_dump(mode="json")


def to_toml(settings: Settings) -> str:
    """The settings as TOML (unset optional values are written as comments)."""
    return _toml_table(as_plain(settings), ())


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _toml_table(data: Mapping[str, Any], path: Sequence[str]) -> str:
    lines: list[str] = []
    tables = []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        elif value is None:
            lines.append(f"# {key} = (unset)")
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    out = "\n".join(lines)
    for key, value in tables:
        sub = (*path, key)
        body = _toml_table(value, sub)
        header = f"[{'.'.join(sub)}]"
        out += ("\n\n" if out else "") + header + ("\n" + body if body else "")
    return out


def field_paths(settings: Settings | None = None) -> list[str]:
    """Every leaf setting as a dotted path (for the example file's coverage test)."""
    def leaves(node: Any, path: tuple[str, ...]) -> Iterator[str]:
        if isinstance(node, Mapping):
            for key, value in node.items():
                yield from leaves(value, (*path, str(key)))
        else:
            yield ".".join(path)

    return list(leaves(as_plain(settings or Settings()), ()))
