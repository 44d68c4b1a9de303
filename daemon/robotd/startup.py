"""The daemon's start-up parts that need little of it but the settings: the MCAP log sink,
the simulated base and the banner that says how to drive the robot."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robotd import __version__
from robotd.bus import describe_endpoints
from robotd.config import Settings, as_plain
from robotd.link_sections import DEFAULT_ENDPOINT, SerialSettings, ZenohSettings
from robotd.logs.budget import Budget
from robotd.logs.schemas import log_schemas
from robotd.logs.sink import McapLogSink
from robotd.protocol import BATCH_FRAME_PERIOD_MS_RANGE, BATCH_STEP_US_MAX, ConfigureBatch

log = logging.getLogger("robotd")


def log_profile(settings: Settings) -> Any:
    """None for the default JSON log; the ros2 profile imports rosbags, so only when chosen."""
    if settings.log.profile != "ros2":
        return None
    from robotd.ros2.log_profile import Ros2LogProfile

    return Ros2LogProfile(settings)


def start_log_sink(
    settings: Settings,
    emit: Callable[[str, str], None],
    first: list[tuple[str, dict[str, Any], int]],
) -> McapLogSink:
    """The running MCAP sink of ``settings.log``; its writer thread's events reach ``emit`` on
    the running loop; ``first`` is what every file begins with."""
    cfg = settings.log
    loop = asyncio.get_running_loop()

    def on_event(kind: str, text: str) -> None:  # writer thread -> loop
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(emit, kind, text)

    sink = McapLogSink(
        Path(cfg.dir),
        schemas=log_schemas,  # read by the writer thread, not before READY
        metadata={
            "name": settings.name,
            "version": __version__,
            "config": json.dumps(as_plain(settings)),
        },
        rotate_seconds=cfg.rotate_seconds,
        rotate_bytes=cfg.rotate_bytes,
        flush_seconds=cfg.flush_seconds,
        retry_seconds=cfg.retry_seconds,
        queue_size=cfg.queue_size,
        on_event=on_event,
        budget=Budget(cfg.max_total_bytes, cfg.min_free_bytes),
        profile=log_profile(settings),
        message_index=cfg.message_index,
    )
    # a killed file's salvage must not hold up control
    sink.start(first=first, salvage_in_background=True)
    return sink


def start_sim(settings: Settings, link_path: Path) -> Any:
    """The simulated base of ``settings.simulation``, started on ``link_path``; the daemon's
    port is its ``path``."""
    from robotd.sim import SimBase
    from robotd.sim.settings import sim_plant, sim_wiring

    s, g = settings.simulation, settings.controller.geometry
    return SimBase(sim_plant(s, g), link_path=link_path, seed=s.seed,
                   corrupt=s.corrupt, drop=s.drop, wiring=sim_wiring(s),
                   telemetry_batches=s.telemetry_batches).start()


def banner(settings: Settings, port: str, simulated: bool) -> None:
    z = settings.zenoh
    name = settings.name
    where = "simulated base on " + port if simulated else port
    log.info("robotd %s: robot %r, serial %s, control period %.3f s",
             __version__, name, where, settings.controller.period)
    log.info("%s; keys robot/%s/*", describe_endpoints(z), name)
    if z.config_file is not None and not z.listen_set:
        # Its endpoints are the file's (TLS, credentials): a plain tcp command would not
        # reach them, and the banner had printed one.
        log.info("drive it:   robotctl --name %s --zenoh-config OPERATOR.json5 cmd-vel 0.2 0 "
                 "--duration 2 (an operator's config for the bus of %s: docs/deploy.md)",
                 name, z.config_file)
        return
    mode_flag = f"--connect {drive_endpoint(z)}"
    log.info("drive it:   robotctl --name %s %s cmd-vel 0.2 0 --duration 2", name, mode_flag)
    log.info("or with any Zenoh client, e.g. zenoh-cli (pip install zenoh-cli):")
    log.info("  zenoh --mode client %s put -k robot/%s/cmd_vel "
             "-v '{\"linear\": 0.2, \"angular\": 0.0}'", mode_flag, name)
    log.info("  zenoh --mode client %s subscribe --decoder json -k robot/%s/odom",
             mode_flag, name)
    log.info("  zenoh --mode client %s get --decoder json -s robot/%s/config",
             mode_flag, name)


def drive_endpoint(z: ZenohSettings) -> str:
    """Where a client reaches the daemon: its first tcp listener, else its first listener of
    any protocol (unixsock-stream, ...), else where it connects (a client, or a peer that
    listens on nothing, is reached through its router)."""
    listen = () if z.mode == "client" else z.listen
    return next((e for e in listen if e.startswith("tcp/")), None) or next(
        iter((*listen, *z.connect)), DEFAULT_ENDPOINT)


def batch_request(serial: SerialSettings, period: float) -> ConfigureBatch | None:
    """The ConfigureBatch robotd asks for: one frame per control period, when batches are wanted
    and the period spans at least two telemetry samples and fits the protocol's range. Not for
    samples further apart than a batch's step holds (65.5 ms): every sample would then be sent
    alone by the step rule, one sampling period late (spec, ConfigureBatch, rule 3)."""
    frame_ms = round(period * 1000)
    lo, hi = BATCH_FRAME_PERIOD_MS_RANGE
    if not serial.telemetry_batches or frame_ms < 2 * serial.telemetry_period_ms:
        return None
    if serial.telemetry_period_ms * 1000 > BATCH_STEP_US_MAX:
        return None
    if not lo <= frame_ms <= hi or serial.batch_lead_ms >= frame_ms:
        return None
    return ConfigureBatch(frame_period_ms=frame_ms, lead_ms=serial.batch_lead_ms)


def bus_open_failure(exc: Exception, name: str) -> tuple[str, bool]:
    """What to do about a Zenoh session that would not open, and whether it is the settings'
    fault (exit 2: systemd does not restart it, as restarting never mends it).

    The settings' own endpoints and config file are checked at validation; these are what a
    Zenoh config file's endpoints, or a protocol this Zenoh build lacks, still let through.
    Show users :func:`robotd.link_sections.zenoh_error_text` of it (no Rust source path)."""
    text = str(exc).lower()
    if "address already in use" in text:
        return (f"Another robotd (a second one named {name!r}?) or a Zenoh router holds that "
                "port: stop it, or choose another with --listen tcp/127.0.0.1:PORT.", True)
    if "unsupported protocol" in text:  # a secure file's TLS only, against a tcp endpoint
        return ("The Zenoh config allows only its own protocols (a secure one: tls): give "
                "tls/... endpoints, or no --listen/--connect (and no listen/connect in "
                "robotd.toml) so that the file's are used.", True)
    if any(marker in text for marker in _MALFORMED):
        return ("An endpoint or the Zenoh config cannot work: endpoints are "
                f"PROTOCOL/HOST:PORT (e.g. {DEFAULT_ENDPOINT}, port 1-65535; docs/daemon.md, "
                "Connectivity), in robotd.toml's [zenoh], the flags or the Zenoh config file.",
                True)
    return "Check the endpoints and the Zenoh config.", False


_MALFORMED = ("invalid socket address", "invalid port", "endpoints must be of the form",
              "json5err", "json error", "not supported for")
"""Zenoh's words for an endpoint or config it cannot parse, or a protocol it was built without
("Unicast not supported for wss protocol"): no restart mends them."""
