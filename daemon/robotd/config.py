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
from typing import Any, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from robotd.contract import ROBOT_NAME_PATTERN
from robotd.core.params import ControllerParams
from robotd.link_sections import (
    LogSettings,
    Ros2Settings,
    SerialSettings,
    SimSettings,
    StatusSettings,
    ZenohSettings,
)
from robotd.messages import quote_key
from robotd.sections import FoxgloveSettings, SafetySettings, WebSettings

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

TUNABLE_SECTIONS: frozenset[str] = frozenset(
    {"pid_left", "pid_right", "limits", "goal", "cmd_timeout", "max_wheel_speed",
     "standstill_speed", "geometry"}
)
"""Keys of ``controller`` the ``config`` queryable may change at run time (gains, limits and
the geometry that check and calibrate correct: the odometry keeps its pose). Period, pwm_max,
telemetry_timeout and tune_deadman need a restart."""


class Settings(BaseModel):
    """Everything the daemon reads at start-up."""

    model_config = _STRICT
    name: str = Field(
        default="bot",
        pattern=ROBOT_NAME_PATTERN,
        description="robot name: key prefix robot/<name>/ (1-64 of A-Z a-z 0-9 _ -)",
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

    @model_validator(mode="after")
    def _timeouts_span_the_periods(self) -> Self:
        # Each section's own ranges cannot see these: a watchdog shorter than two command
        # periods stops the motors between commands, and a telemetry timeout shorter than two
        # telemetry intervals drops the link (and the travel between samples) between frames.
        period_ms = self.controller.period * 1000.0
        if self.serial.watchdog_ms < 2.0 * period_ms:
            raise ValueError(
                f"serial.watchdog_ms ({self.serial.watchdog_ms} ms) must be at least two "
                f"control periods ({2.0 * period_ms:g} ms at controller.period = "
                f"{self.controller.period:g} s): the firmware would stop the motors whenever "
                "one command is late or lost; raise it or shorten the period")
        interval = max(self.serial.telemetry_period_ms / 1000.0, self.controller.period)
        if self.controller.telemetry_timeout < 2.0 * interval:
            raise ValueError(
                f"controller.telemetry_timeout ({self.controller.telemetry_timeout:g} s) must "
                f"be at least two telemetry intervals ({2.0 * interval:g} s: the longer of "
                "serial.telemetry_period_ms and controller.period): the link would be judged "
                "down between samples; raise it or shorten the periods")
        z = self.zenoh
        if self.ros2.enabled and z.mode != "client" and (z.config_file is None or z.listen_set):
            own = next((e for e in z.listen if same_endpoint(e, self.ros2.router)), None)
            if own is not None:
                raise ValueError(
                    f"ros2.router ({self.ros2.router}) is robotd's own bus (zenoh.listen "
                    f"{own}): the bridge would talk to robotd, not to ROS 2; give the "
                    "rmw_zenohd endpoint (--ros2 tcp/<ros-host>:7447) or move robotd's bus "
                    "off the router's port (--listen tcp/127.0.0.1:7448)")
        return self


# Which loopback addresses a listener on a host reaches, by address family: 0.0.0.0 takes
# IPv4 only, [::] both (Linux's dual stack); localhost may resolve to either.
_REACHES = {
    "0.0.0.0": {"127.0.0.1", "localhost"},
    "127.0.0.1": {"127.0.0.1", "localhost"},
    "[::]": {"127.0.0.1", "localhost", "[::1]"},
    "[::1]": {"[::1]", "localhost"},
}


def same_endpoint(listen: str, connect: str) -> bool:
    """Does connecting to `connect` reach what listens on `listen` (``proto/host:port``)?"""
    def parts(endpoint: str) -> tuple[str, str, str]:
        proto, _, address = endpoint.split("#", 1)[0].split("?", 1)[0].partition("/")
        host, _, port = address.rpartition(":")
        return proto, host.lower(), port

    (lp, lh, lport), (cp, ch, cport) = parts(listen), parts(connect)
    if (lp, lport) != (cp, cport):
        return False
    return lh == ch or ch in _REACHES.get(lh, set())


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
            where = ".".join(quote_key(p) for p in loc) or "(top level)"
            text = err["msg"].removeprefix("Value error, ")  # pydantic's, before a validator's
            origin = next(
                (f" (from --{k.replace('_', '-')})" for k, p in _FLAG_PATHS.items()
                 if p in flags and loc[: len(p)] == p),
                "",
            )
            got = err.get("input")
            shown = f" (got {got!r})" if not isinstance(got, dict | list) else ""
            if not loc and err["type"] == "value_error":  # across sections: names its fields
                named = "".join(f" (from --{k.replace('_', '-')})" for k, p in
                                _FLAG_PATHS.items() if p in flags and ".".join(p) in err["msg"])
                problems.append(text + named)
            elif err["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
                problems.append(f"{where}: unknown key{origin}")
            else:
                problems.append(f"{where}: {text}{shown}{origin}")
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
        # A TOML basic string is JSON's but for two things: a character beyond U+FFFF is
        # itself (JSON's surrogate pair escapes are no TOML), and DEL must be escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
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
