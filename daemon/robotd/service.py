"""The daemon: one asyncio TaskGroup of the serial link, the control loop, the bus and health.

``robotd`` (console script) = :func:`main`. The control loop ticks on absolute deadlines
(:mod:`robotd.ticker`); each tick hands the newest telemetry and the commands received since
the previous tick to ``core.controller.Controller.tick`` once and sends its PWM. Everything
the daemon is told arrives through :mod:`robotd.bus`, is validated by :mod:`robotd.messages`
here on the loop, and is either a controller command or an answered rejection.

Process behaviour: SIGTERM/SIGINT -> zero PWM, bus and logs closed, exit 0. A crash of any task
-> zero PWM, exit 1. A bad configuration -> exit 2 before anything starts. systemd: READY=1
after the first tick, WATCHDOG=1 from the ticking loop only, STATUS= once per status period.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import os
import signal
import sys
import tempfile
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

from robotd import __version__
from robotd.bus import Bus, Inbound, describe_endpoints
from robotd.config import (
    TUNABLE_SECTIONS,
    ConfigError,
    Settings,
    add_arguments,
    as_plain,
    settings_from_args,
    to_toml,
    unknown_keys,
)
from robotd.core import controller as core
from robotd.core.params import ControllerParams
from robotd.link import Link, LinkState, TelemetrySample
from robotd.logsink import LogSink, NullLogSink
from robotd.messages import (
    CmdVel,
    ConfigChange,
    Goal,
    PayloadError,
    describe,
    log_schemas,
    parse_input,
)
from robotd.protocol import Configure
from robotd.sdnotify import Notifier
from robotd.ticker import DeadlineTicker, Window

log = logging.getLogger("robotd")

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
MAX_COMMANDS_PER_TICK = 256
"""A flood beyond this many commands within one tick is dropped (counted); stops never are."""
EVENTS_PER_KEY_PER_SECOND = 10
"""Rejections beyond this rate are counted but not each announced on ``events``."""


class _Shutdown(Exception):
    """Raised inside the TaskGroup to end it on a signal (not an error)."""


def _now_ns() -> int:
    return time.time_ns()


class _EventLimiter:
    """At most ``rate`` events per key per second; the rest are only counted."""

    def __init__(self, rate: int) -> None:
        self.rate = rate
        self._windows: dict[str, deque[float]] = {}
        self.suppressed = 0

    def allow(self, key: str, now: float) -> bool:
        window = self._windows.setdefault(key, deque())
        while window and now - window[0] > 1.0:
            window.popleft()
        if len(window) >= self.rate:
            self.suppressed += 1
            return False
        window.append(now)
        return True


class Daemon:
    """One robot: settings in, a running service until a signal (or a crash)."""

    def __init__(self, settings: Settings, *, env: Mapping[str, str] | None = None) -> None:
        self.settings = settings
        self.notifier = Notifier(env)
        self.controller = core.Controller(settings.controller)
        self.revision = 0
        self.started = time.monotonic()
        self.sink: LogSink = NullLogSink("not started")
        self.bus: Bus | None = None
        self.link: Link | None = None
        self.sim: Any = None
        self.ticker: DeadlineTicker | None = None
        self.work = Window()
        self.last_output: core.TickOutput | None = None
        self.rejected: dict[str, int] = {}
        self.controller_rejected = 0
        self.commands_dropped = 0
        self._limiter = _EventLimiter(EVENTS_PER_KEY_PER_SECOND)
        self._commands: list[core.Command] = []
        self._pending_params: ControllerParams | None = None
        self._pending_queries: list[Any] = []
        self._last_sample: TelemetrySample | None = None
        self._stop_event: asyncio.Event | None = None
        self._ready = False
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None
        self.port = settings.serial.port

    # ------------------------------------------------------------------ lifecycle

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._stop_event.set)
        code = EXIT_OK
        try:
            self._start_sink()
            if self.settings.sim:
                self._start_sim()
            self.bus = Bus(self.settings.zenoh, self.settings.name, loop, self._on_inbound)
            try:
                self.bus.open()
            except Exception as exc:
                log.error(
                    "cannot open the Zenoh session (%s): %s. Is another robotd or zenohd "
                    "using the port? Choose another with --listen tcp/127.0.0.1:PORT.",
                    describe_endpoints(self.settings.zenoh), exc,
                )
                return EXIT_FAILED
            self.link = self._make_link()
            self._banner()
            self._event("started", f"robotd {__version__} started", data={"port": self.port})
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._link_task(), name="link")
                    tg.create_task(self._control_loop(), name="control")
                    tg.create_task(self._status_loop(), name="status")
                    tg.create_task(self._wait_shutdown(), name="signals")
            except* _Shutdown:
                log.info("stopping on signal")
        except Exception:
            log.critical("a daemon task crashed; motors stopped", exc_info=True)
            code = EXIT_FAILED
        finally:
            self._shutdown()
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
        return code

    async def _link_task(self) -> None:
        """The link's run(), cancelled only after the motors got their zero.

        When the TaskGroup ends (signal or a crash elsewhere) every task is cancelled at once,
        in no particular order; if the link went first, the control loop's final zero PWM
        would find the port closed. So the link runs shielded: on cancellation this task
        sends the zero while the port is still open, then stops the link.
        """
        assert self.link is not None
        inner = asyncio.create_task(self.link.run(), name="link.run")
        try:
            await asyncio.shield(inner)
        except asyncio.CancelledError:
            self._zero_motors("shutdown")
            inner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await inner
            raise

    async def _wait_shutdown(self) -> None:
        assert self._stop_event is not None
        await self._stop_event.wait()
        raise _Shutdown

    def request_stop(self) -> None:
        """Ask the daemon to stop (as SIGTERM does)."""
        if self._stop_event is not None:
            self._stop_event.set()

    def _shutdown(self) -> None:
        self.notifier.notify(STOPPING=1, STATUS="stopping")
        self._zero_motors("shutdown")
        if self.bus is not None:
            for query in self._pending_queries:
                self.bus.reply_err(query, {"error": "daemon shutting down"})
            self._pending_queries.clear()
            self._event("stopping", "robotd stopping: motors zeroed")
            self.bus.close()
        self.sink.close()
        if self.sim is not None:
            self.sim.close()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
        self.notifier.close()
        logging.getLogger().handlers[:] = [
            h for h in logging.getLogger().handlers if not getattr(h, "_robotd_sink", False)
        ]

    def _zero_motors(self, why: str) -> None:
        link = self.link
        if link is not None and link.up:
            seq = link.send_motor(0, 0)
            self.sink.log("/serial/motor", {"seq": seq, "left": 0, "right": 0, "why": why},
                          _now_ns())

    # ------------------------------------------------------------------ parts

    def _start_sink(self) -> None:
        cfg = self.settings.log
        if not cfg.enabled:
            self.sink = NullLogSink("disabled in config")
            return
        try:
            from robotd.logger import McapLogHandler, McapLogSink
        except ImportError as exc:  # logger not available: control goes on
            self.sink = NullLogSink(f"logger unavailable: {exc}")
            return
        loop = asyncio.get_running_loop()

        def on_event(kind: str, text: str) -> None:  # writer thread -> loop
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._event, kind, text)

        sink = McapLogSink(
            Path(cfg.dir),
            schemas=log_schemas(),
            metadata={
                "name": self.settings.name,
                "version": __version__,
                "config": json.dumps(as_plain(self.settings)),
            },
            rotate_seconds=cfg.rotate_seconds,
            rotate_bytes=cfg.rotate_bytes,
            flush_seconds=cfg.flush_seconds,
            queue_size=cfg.queue_size,
            on_event=on_event,
        )
        sink.start()
        self.sink = sink
        handler = McapLogHandler(sink, level=logging.INFO)
        handler._robotd_sink = True  # type: ignore[attr-defined]
        logging.getLogger().addHandler(handler)
        self.sink.log("/config", {"revision": 0, "config": as_plain(self.settings)}, _now_ns())

    def _start_sim(self) -> None:
        from robotd.sim import SimBase
        from robotd.sim.settings import sim_plant, sim_wiring

        s, g = self.settings.simulation, self.settings.controller.geometry
        if s.link_path is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="robotd-sim-")
            link_path = Path(self._tmpdir.name) / "robot-base"
        else:
            link_path = Path(s.link_path)
        self.sim = SimBase(sim_plant(s, g), link_path=link_path, seed=s.seed,
                           corrupt=s.corrupt, drop=s.drop, wiring=sim_wiring(s)).start()
        self.port = self.sim.path

    def _make_link(self) -> Link:
        s = self.settings.serial
        return Link(
            self.port,
            baudrate=s.baud,
            backoff_max=s.reconnect_interval,
            configure=Configure(telemetry_period_ms=s.telemetry_period_ms,
                                watchdog_ms=s.watchdog_ms),
            on_state=self._on_link_state,
            on_telemetry=self._on_telemetry,
            on_event=self._on_link_event,
        )

    def _banner(self) -> None:
        assert self.bus is not None
        z = self.settings.zenoh
        name = self.settings.name
        where = "simulated base on " + self.port if self.sim is not None else self.port
        log.info("robotd %s: robot %r, serial %s, control period %.3f s",
                 __version__, name, where, self.settings.controller.period)
        log.info("%s; keys robot/%s/*", describe_endpoints(z), name)
        endpoint = next((e for e in z.listen if e.startswith("tcp/")), None) or (
            z.connect[0] if z.connect else "tcp/127.0.0.1:7447"
        )
        mode_flag = f"--connect {endpoint}"
        log.info("drive it:   robotctl --name %s %s cmd-vel 0.2 0 --duration 2", name, mode_flag)
        log.info("or with any Zenoh client, e.g. zenoh-cli (pip install zenoh-cli):")
        log.info("  zenoh --mode client %s put -k robot/%s/cmd_vel "
                 "-v '{\"linear\": 0.2, \"angular\": 0.0}'", mode_flag, name)
        log.info("  zenoh --mode client %s subscribe --decoder json -k robot/%s/odom",
                 mode_flag, name)
        log.info("  zenoh --mode client %s get --decoder json -s robot/%s/config",
                 mode_flag, name)

    # ------------------------------------------------------------------ events

    def _event(
        self, kind: str, text: str, *, key: str | None = None, data: dict[str, Any] | None = None
    ) -> None:
        payload: dict[str, Any] = {"stamp": time.time(), "kind": kind, "text": text}
        if key is not None:
            payload["key"] = key
        if data is not None:
            payload["data"] = data
        if self.bus is not None:
            self.bus.publish("events", payload)
        self.sink.log("/events", payload, _now_ns())
        level = logging.WARNING if kind in ("rejected", "config_rejected", "fault",
                                            "link_down", "log_off") else logging.INFO
        log.log(level, "event %s%s: %s", kind, f" [{key}]" if key else "", text)

    def _reject(self, key: str, reason: str) -> None:
        self.rejected[key] = self.rejected.get(key, 0) + 1
        if self._limiter.allow(key, time.monotonic()):
            self._event("rejected", f"{key} rejected: {reason}", key=key)

    def _on_link_state(self, up: bool, reason: str) -> None:
        # The controller reports link_up/link_down too (it also watches telemetry freshness);
        # this event carries the link's own reason.
        self._event("link", reason, data={"up": up})

    def _on_link_event(self, kind: str, detail: str) -> None:
        self._event(kind, detail, data={"source": "link"})

    def _on_telemetry(self, sample: TelemetrySample) -> None:
        t = sample.telemetry
        self.sink.log(
            "/serial/telemetry",
            {"seq": sample.seq, "received": sample.received, "mcu_us": t.mcu_us, "left": t.left,
             "right": t.right, "flags": int(t.flags), "last_motor_seq": t.last_motor_seq,
             "pwm_left": t.pwm_left, "pwm_right": t.pwm_right},
            _now_ns(),
        )

    # ------------------------------------------------------------------ inputs (loop)

    def _on_inbound(self, items: list[Inbound]) -> None:
        for item in items:
            try:
                self._handle(item)
            except Exception:  # a bug in handling one input must not stop the daemon
                log.exception("handling %s failed", item.key)
                self._reject(item.key, "internal error while handling it (see the daemon log)")
                if item.query is not None and self.bus is not None:
                    self.bus.reply_err(item.query, {"error": "internal error"})

    def _handle(self, item: Inbound) -> None:
        if item.key in ("cmd_vel", "goal", "tune") and len(self._commands) >= MAX_COMMANDS_PER_TICK:
            self.commands_dropped += 1
            return
        if item.key == "stop":
            # Any payload means stop; it is not parsed (a stop must never be refused).
            self._commands.append(core.Stop(t=item.received))
            self.sink.log("/stop", {"size": item.size}, _now_ns())
            return
        if item.key == "config":
            self._handle_config(item)
            return
        if item.key == "status":
            assert self.bus is not None and item.query is not None
            self.bus.reply(item.query, self.status(), short="status")
            return
        if item.payload is None:
            self._reject(item.key, f"payload too large: {item.size} bytes")
            return
        try:
            if item.key == "cmd_vel":
                msg = parse_input(CmdVel, item.payload)
                self._commands.append(core.CmdVel(msg.linear, msg.angular, item.received))
                self.sink.log("/cmd_vel", msg.model_dump(), _now_ns())
                self._note_limited(msg)
            elif item.key == "goal":
                goal = parse_input(Goal, item.payload)
                self._commands.append(core.Goal(goal.x, goal.y, goal.theta, item.received))
                self.sink.log("/goal", goal.model_dump(), _now_ns())
            elif item.key == "tune":
                from robotd.tune_messages import tune_command_from_payload

                tune = tune_command_from_payload(item.payload, item.received)
                self._commands.append(tune)
                self.sink.log("/tune", json.loads(item.payload), _now_ns())
        except PayloadError as exc:
            self._reject(item.key, str(exc))

    def _note_limited(self, msg: CmdVel) -> None:
        limits = self._live_params().limits
        over = []
        for name, value, lim in (("linear", msg.linear, limits.linear),
                                 ("angular", msg.angular, limits.angular)):
            hi, lo = lim.max_velocity, lim.min_velocity
            if (hi is not None and value > hi) or (lo is not None and value < lo):
                over.append(f"{name} {value} outside [{lo}, {hi}]")
        if over and self._limiter.allow("cmd_vel/limited", time.monotonic()):
            self._event("limited", "cmd_vel limited: " + "; ".join(over), key="cmd_vel")

    def _live_params(self) -> ControllerParams:
        return self._pending_params or self.controller.params

    def live_config(self) -> dict[str, Any]:
        live = self.settings.model_copy(update={"controller": self._live_params()})
        return {"revision": self.revision, "config": as_plain(live)}

    def _handle_config(self, item: Inbound) -> None:
        assert self.bus is not None and item.query is not None
        query = item.query
        if item.payload is not None and not item.payload.strip():
            self.bus.reply(query, self.live_config())
            return
        if item.payload is None and item.size == 0:
            self.bus.reply(query, self.live_config())
            return
        try:
            if item.payload is None:
                raise PayloadError(f"payload too large: {item.size} bytes")
            change = parse_input(ConfigChange, item.payload)
            params = self._merge_params(change.controller)
        except PayloadError as exc:
            self.rejected["config"] = self.rejected.get("config", 0) + 1
            self._event("config_rejected", f"config change rejected: {exc}", key="config")
            self.bus.reply_err(query, {"error": str(exc)})
            return
        self._pending_params = params
        self.revision += 1
        self._pending_queries.append(query)
        self._event("config_changed", f"config revision {self.revision} accepted",
                    key="config", data={"change": change.controller})
        self.sink.log("/config", {"revision": self.revision, "change": change.controller,
                                  "config": self.live_config()["config"]}, _now_ns())

    def _merge_params(self, change: dict[str, Any]) -> ControllerParams:
        if not change:
            raise PayloadError('nothing to change: give {"controller": {...}}')
        fixed = sorted(set(change) - TUNABLE_SECTIONS)
        if fixed:
            raise PayloadError(
                "; ".join(f"controller.{k}: cannot change at run time" for k in fixed)
                + f" (changeable: {', '.join(sorted(TUNABLE_SECTIONS))})"
            )
        base = self._live_params().model_dump(mode="json")
        merged = _deep_merge(base, change)
        try:
            params = ControllerParams.model_validate_json(json.dumps(merged), strict=True)
        except ValueError as exc:  # ValidationError, or NaN from json.dumps
            text = describe(exc) if hasattr(exc, "errors") else str(exc)
            raise PayloadError(_prefix_fields(text)) from None
        unknown = unknown_keys(merged, params.model_dump(mode="json"))
        if unknown:
            raise PayloadError("; ".join(f"controller.{u}: unknown key" for u in unknown))
        return params

    # ------------------------------------------------------------------ the control loop

    async def _control_loop(self) -> None:
        self.ticker = ticker = DeadlineTicker(self.settings.controller.period)
        loop = asyncio.get_running_loop()
        watchdog = self.notifier.watchdog_seconds
        next_watchdog = 0.0
        try:
            while True:
                await ticker.next()
                start = loop.time()
                self._tick(start)
                self.work.add(loop.time() - start)
                if not self._ready:
                    self._ready = True
                    self.notifier.notify(READY=1, STATUS="ticking")
                if watchdog is not None and start >= next_watchdog:
                    self.notifier.notify(WATCHDOG=1)
                    next_watchdog = start + watchdog / 2
        finally:
            self._zero_motors("control loop ended")

    def _tick(self, now: float) -> None:
        assert self.link is not None and self.bus is not None
        link = self.link
        sample = link.latest_telemetry()
        telemetry = None
        if sample is not None and sample is not self._last_sample:
            t = sample.telemetry
            telemetry = core.Telemetry(t.mcu_us, t.left, t.right)
            self._last_sample = sample
        if self.bus.stop_flag.is_set():
            self.bus.stop_flag.clear()
            # The sample itself is queued too; this makes sure a stop raced past the deque
            # (queue full) still wins at this tick.
            if not any(isinstance(c, core.Stop) for c in self._commands):
                self._commands.append(core.Stop(t=now))
        params, self._pending_params = self._pending_params, None
        # Stop beats everything: a stop that arrived in the same tick as a cmd_vel or goal is
        # applied last, whatever order Zenoh delivered them in (different keys are not
        # ordered with respect to each other).
        commands = sorted(self._commands, key=lambda c: isinstance(c, core.Stop))
        tick_in = core.TickInput(
            now=now, telemetry=telemetry, link_up=link.up, commands=tuple(commands),
            params=params,
        )
        self._commands.clear()
        out = self.controller.tick(tick_in)
        self.last_output = out
        stamp_ns = _now_ns()
        if link.up:
            seq = link.send_motor(out.pwm_left, out.pwm_right)
            self.sink.log("/serial/motor", {"seq": seq, "left": out.pwm_left,
                                            "right": out.pwm_right}, stamp_ns)
        odom = self._odom(out, stamp_ns / 1e9)
        tune = getattr(out, "tune", None)
        wheels = {"stamp": odom["stamp"], "tick": odom["tick"],
                  "left": _wheel(out.left), "right": _wheel(out.right),
                  "tune": None if tune is None else dataclasses.asdict(tune)}
        self.bus.publish("odom", odom)
        self.bus.publish("wheels", wheels)
        self._log_tick(tick_in, out, odom, wheels, stamp_ns)
        if self.sim is not None:
            pose = self.sim.truth()
            truth = {"stamp": odom["stamp"], "x": pose.x, "y": pose.y, "theta": pose.theta}
            self.bus.publish("sim/truth", truth)
            self.sink.log("/sim/truth", truth, stamp_ns)
        for ev in out.events:
            if ev.kind == "rejected":
                self.controller_rejected += 1
            self._event(ev.kind, ev.detail or ev.kind, data={"source": "controller"})
        if params is not None:
            for query in self._pending_queries:
                self.bus.reply(query, self.live_config())
            self._pending_queries.clear()

    def _odom(self, out: core.TickOutput, stamp: float) -> dict[str, Any]:
        assert self.ticker is not None
        return {
            "stamp": stamp, "frame_id": "odom", "child_frame_id": "base_link",
            "x": out.x, "y": out.y, "theta": out.theta, "v": out.v, "w": out.w,
            "cmd_v": out.cmd_v, "cmd_w": out.cmd_w,
            "limited_v": out.limited_v, "limited_w": out.limited_w,
            "mode": out.mode, "tick": self.ticker.ticks,
            "goal": None if out.goal is None else _goal(out.goal),
        }

    def _log_tick(
        self, tick_in: core.TickInput, out: core.TickOutput, odom: dict[str, Any],
        wheels: dict[str, Any], stamp_ns: int,
    ) -> None:
        from robotd.foxglove import frame_transform, pose_in_frame

        sink = self.sink
        sink.log("/control/input", tick_in.to_dict(), stamp_ns)
        sink.log("/control/output", out.to_dict(), stamp_ns)
        sink.log("/odom", odom, stamp_ns)
        sink.log("/wheels", wheels, stamp_ns)
        sink.log("/tf", frame_transform(stamp_ns, out.x, out.y, out.theta), stamp_ns)
        sink.log("/pose", pose_in_frame(stamp_ns, out.x, out.y, out.theta), stamp_ns)

    # ------------------------------------------------------------------ health

    async def _status_loop(self) -> None:
        period = self.settings.status.period
        while True:
            await asyncio.sleep(period)
            status = self.status()
            assert self.bus is not None
            self.bus.publish("status", status)
            self.sink.log("/status", status, _now_ns())
            if self._ready:
                loop = status["loop"]
                self.notifier.notify(
                    STATUS=f"mode {status['mode']}, link {status['link']['state']}, "
                    f"{loop['ticks']} ticks, {loop['late']} late, {loop['missed']} missed"
                )

    def status(self) -> dict[str, Any]:
        ticker, link, bus = self.ticker, self.link, self.bus
        out = self.last_output
        hello = link.hello if link is not None else None
        firmware = None if hello is None else f"{hello.fw_major}.{hello.fw_minor}.{hello.fw_patch}"
        link_state = "down"
        if link is not None:
            link_state = {LinkState.UP: "up", LinkState.CONNECTING: "connecting",
                          LinkState.HANDSHAKE: "connecting"}.get(link.state, "down")
        return {
            "stamp": time.time(),
            "name": self.settings.name,
            "version": __version__,
            "uptime": time.monotonic() - self.started,
            "mode": out.mode if out is not None else "starting",
            "sim": self.sim is not None,
            "firmware": firmware,
            "link": {
                "state": link_state,
                "port": self.port,
                "firmware": firmware,
                "reason": link.reason if link is not None else None,
                "detail": link.counters.as_dict() if link is not None else {},
            },
            "loop": {
                "period": self.settings.controller.period,
                "ticks": ticker.ticks if ticker else 0,
                "late": ticker.late if ticker else 0,
                "missed": ticker.missed if ticker else 0,
                "lateness": ticker.lateness.stats_ms() if ticker else Window().stats_ms(),
                "work": self.work.stats_ms(),
            },
            "errors": {
                "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()),
                "controller_rejected": self.controller_rejected,
                "events_suppressed": self._limiter.suppressed,
                "bus_dropped": bus.stats.dropped_queue_full if bus else 0,
                "commands_dropped": self.commands_dropped,
                "bus_publish_errors": bus.stats.publish_errors if bus else 0,
                "link_last_error": link.last_error if link is not None else None,
            },
            "log": self.sink.status(),
            "goal": None if out is None or out.goal is None else _goal(out.goal),
            "config_revision": self.revision,
        }


# ---------------------------------------------------------------------- helpers


def _wheel(w: core.WheelOutput) -> dict[str, Any]:
    return {"counts": w.counts, "target": w.target, "measured": w.measured, "p": w.p, "i": w.i,
            "d": w.d, "ff": w.ff, "pwm": w.pwm}


def _goal(g: core.GoalStatus) -> dict[str, Any]:
    return {"x": g.x, "y": g.y, "theta": g.theta, "distance": g.distance,
            "heading_error": g.heading_error}


def _deep_merge(base: dict[str, Any], change: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in change.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _prefix_fields(text: str) -> str:
    return "; ".join(f"controller.{part}" if part and part[0].isalpha() else part
                     for part in text.split("; "))


# ---------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robotd",
        description="Differential-drive robot daemon: 100 ms control loop, Zenoh bus, MCAP logs.",
    )
    add_arguments(parser)
    parser.add_argument(
        "--print-config", nargs="?", const="toml", choices=("toml", "json"), metavar="FORMAT",
        help="print the merged configuration (toml or json) and exit",
    )
    parser.add_argument("--log-level", default="INFO", help="stderr log level (default INFO)")
    parser.add_argument("--version", action="version", version=f"robotd {__version__}")
    return parser


def setup_logging(level: str, env: Mapping[str, str] | None = None) -> None:
    env = os.environ if env is None else env
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_robotd_stderr", False):
            root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    if env.get("JOURNAL_STREAM"):
        # journald adds the time itself
        handler.setFormatter(_JournalFormatter("%(levelname)-7s %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(message)s"))
    handler._robotd_stderr = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level.upper() if isinstance(level, str) else level)


class _JournalFormatter(logging.Formatter):
    """``<N>message``: journald reads the syslog priority prefix (SyslogLevelPrefix=yes)."""

    PRIORITY: ClassVar[dict[int, int]] = {
        logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
        logging.CRITICAL: 2,
    }

    def format(self, record: logging.LogRecord) -> str:
        prio = self.PRIORITY.get(record.levelno, 6)
        return f"<{prio}>{super().format(record)}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        settings = settings_from_args(args)
    except ConfigError as exc:
        print(f"robotd: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.print_config is not None:
        if args.print_config == "json":
            print(json.dumps(as_plain(settings), indent=2))
        else:
            print(to_toml(settings))
        return EXIT_OK
    try:
        setup_logging(args.log_level)
    except ValueError as exc:
        print(f"robotd: --log-level: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return asyncio.run(Daemon(settings).run())


if __name__ == "__main__":
    sys.exit(main())
