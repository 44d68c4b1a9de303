"""The daemon: one asyncio TaskGroup of the serial link, the control loop, the bus and health.

Wiring, in one place: front-ends (the Zenoh bus, and the optional bridges of
:mod:`robotd.frontends`) call the one :class:`robotd.commands.CommandPort`, which feeds the pure
:class:`robotd.inbox.Inbox`. The control loop ticks on absolute deadlines
(:mod:`robotd.ticker`); each tick takes the inbox's batch and the newest telemetry, calls
``core.controller.Controller.tick`` once, sends its PWM, turns the output into one
:class:`robotd.snapshot.Snapshot` and hands it to every output adapter (bus, MCAP, bridges).

Process behaviour: SIGTERM/SIGINT -> zero PWM, bus and logs closed, exit 0. A crash of any task
-> zero PWM, exit 1. systemd: READY=1 after the first tick, WATCHDOG=1 from the ticking loop
only, STATUS= once per status period.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import signal
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robotd import __version__
from robotd.announce import Announcer, crash_text
from robotd.bus import Bus, describe_endpoints
from robotd.bus_frontend import ZenohFrontEnd
from robotd.commands import CommandPort
from robotd.config import Settings, as_plain
from robotd.core import controller as core
from robotd.core.odometry import Pose
from robotd.election import rival
from robotd.estop_record import EstopRecord
from robotd.events import EventLimiter
from robotd.frontends import FrontEndContext, FrontEndError
from robotd.frontends import enabled as frontends_enabled
from robotd.inbox import EstopState, Inbox, InboxParams
from robotd.link import Link, TelemetrySample
from robotd.link_sections import zenoh_error_text
from robotd.log_rate import LIBRARY_LOG_RATE, report_suppressed
from robotd.logs.api import LogSink, McapLogHandler, NullLogSink
from robotd.outputs import BusOutput, LogOutput
from robotd.protocol import Configure
from robotd.sdnotify import Notifier
from robotd.snapshot import OutputAdapter, build_snapshot
from robotd.startup import banner, batch_request, bus_open_failure, start_log_sink, start_sim
from robotd.status import status_line, status_payload
from robotd.tick_samples import SampleBuffer
from robotd.ticker import DeadlineTicker, Window
from robotd.wiring_check import WiringCheck

log = logging.getLogger("robotd")

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
ELECTION_SETTLE_S = 0.3
"""How long a connected daemon watches for twins' instance tokens before it takes the name."""


class _Shutdown(Exception):
    """Raised inside the TaskGroup to end it on a signal (not an error)."""


def _now_ns() -> int:
    return time.time_ns()


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
"""Each ends the daemon the one way (motors zeroed, log finished): SIGHUP too, a closed ssh
session or terminal, whose default had killed it with the last PWM still applied."""


class Daemon:
    """One robot: settings in, a running service until a signal (or a crash)."""

    def __init__(self, settings: Settings, *, env: Mapping[str, str] | None = None) -> None:
        self.settings = settings
        self.notifier = Notifier(env)
        self.controller = core.Controller(settings.controller)
        self.started = time.monotonic()
        self.sink: LogSink = NullLogSink("not started")
        safety = settings.safety
        # A latch of the previous run holds (a crash, a watchdog kill, a restart): only a
        # release ends an e-stop.
        self.estop_record = EstopRecord(settings.log.dir)
        self._estop_restored = self.estop_record.restore()
        self.inbox = Inbox(
            InboxParams(max_commands_per_tick=safety.max_commands_per_tick,
                        priorities=safety.priorities(),
                        default_timeout=settings.controller.cmd_timeout),
            latched=self._estop_restored or (
                EstopState(True, time.time(), "config", "[safety] start_latched")
                if safety.start_latched else None),
        )
        self.outputs: list[OutputAdapter] = []
        self.announcer = Announcer(self.outputs, EventLimiter())
        self._event = self.announcer.event
        self.commands = CommandPort(self.inbox, settings, lambda: self.controller.params,
                                    self._event, self._record, on_estop=self._keep_estop,
                                    limiter=self.announcer.limiter)
        self.bus: Bus | None = None
        self.zenoh: ZenohFrontEnd | None = None
        self.link: Link | None = None
        self.sim: Any = None
        self.ticker: DeadlineTicker | None = None
        self.work = Window()
        self.last_output: core.TickOutput | None = None
        self.controller_rejected = 0
        self.samples = SampleBuffer()  # what the link delivered since the previous tick
        self._stop_event: asyncio.Event | None = None
        self._ready = False
        self._started = False  # the `started` event is out: the daemon serves the robot
        self._next_watchdog = 0.0  # loop time of the next systemd WATCHDOG=1
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None
        self.port = settings.serial.port
        self.wiring: WiringCheck | None = None

    # ------------------------------------------------------------------ lifecycle

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        for sig in STOP_SIGNALS:
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._stop_event.set)
        code, why = EXIT_OK, "start-up refused"
        try:
            try:  # imported before anything starts: a missing extra is a setting's error
                runners = frontends_enabled(self.settings)
            except FrontEndError as exc:
                log.error("%s", exc)
                return EXIT_USAGE
            self._start_sink()
            if self.settings.sim:
                try:
                    self._start_sim()
                except (OSError, ValueError) as exc:
                    log.error("cannot start the simulated base on %s: %s",
                              self.settings.simulation.link_path or "a temporary directory", exc)
                    return EXIT_USAGE
            if self.settings.safety.require_wiring_check:
                self.wiring = WiringCheck(self.settings, self.port, self.commands, self._event)
            self.bus = Bus(self.settings.zenoh, self.settings.name, loop, self._on_inbound,
                           on_twin=self._on_twin)
            try:
                self.bus.open()
            except Exception as exc:
                hint, ours = bus_open_failure(exc, self.settings.name)
                log.error("cannot open the Zenoh session (%s): %s. %s",
                          describe_endpoints(self.settings.zenoh), zenoh_error_text(exc), hint)
                return EXIT_USAGE if ours else EXIT_FAILED
            other = await self._elect()
            if other is not None:
                log.error("another robotd named %r is already running on this bus (instance "
                          "%s): refusing to start a second master for the same robot",
                          self.settings.name, other)
                return EXIT_USAGE
            self.bus.declare()
            self.zenoh = ZenohFrontEnd(self.bus, self.commands, self.status)
            self.outputs.append(BusOutput(self.bus))
            self.link = self._make_link()
            banner(self.settings, self.port, self.sim is not None)
            self._event("started", f"robotd {__version__} started", data={"port": self.port})
            self._started = True
            if self._estop_restored is not None:
                self.announcer.restored_estop(self._estop_restored)
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._link_task(), name="link")
                    tg.create_task(self._control_loop(), name="control")
                    tg.create_task(self._status_loop(), name="status")
                    tg.create_task(self._wait_shutdown(), name="signals")
                    ctx = self._frontend_context(loop)
                    for name, runner in runners:
                        tg.create_task(runner(ctx), name=name)
            except* _Shutdown:
                log.info("stopping on signal")
                why = "asked to stop"
            except* FrontEndError as group:
                for exc in group.exceptions:
                    log.error("%s", exc)
                code, why = EXIT_USAGE, f"a front-end failed: {group.exceptions[0]}"
        except Exception as exc:
            log.critical("a daemon task crashed; motors stopped", exc_info=True)
            code = EXIT_FAILED
            why = f"a task crashed: {crash_text(exc)}"
        finally:
            self._shutdown(why)
            for sig in STOP_SIGNALS:
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
        return code

    async def _elect(self) -> str | None:
        """The running daemon this one must yield to (see :mod:`robotd.election`), or None."""
        bus = self.bus
        assert bus is not None
        if bus.connected():
            # Tokens of connected nodes arrive within milliseconds; the window covers two
            # daemons started at the same moment, which must each see the other's token.
            await asyncio.sleep(ELECTION_SETTLE_S)
        alive = bus.alive_present()  # blocks up to 0.2 s: the instances seen are read after
        return rival(bus.zid, bus.instances(), alive)

    def _on_twin(self, zid: str, appeared: bool) -> None:
        if appeared:
            # A newcomer refuses itself at its start; one that is master too (the two started
            # apart, docs/safety.md) is not: both then obey, which this says.
            self._event("twin", f"another robotd named {self.settings.name!r} appeared on the "
                        f"bus (instance {zid}): a newcomer refuses to start, but if it is "
                        "master too (started apart), both obey commands: stop one",
                        data={"instance": zid})
        else:
            self._event("twin", f"the other robotd instance {zid} left", data={"instance": zid})

    def _frontend_context(self, loop: asyncio.AbstractEventLoop) -> FrontEndContext:
        return FrontEndContext(
            settings=self.settings, commands=self.commands, add_output=self.outputs.append,
            remove_output=self.outputs.remove, status=self.status, loop=loop, log=log,
        )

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

    def _shutdown(self, why: str) -> None:
        self.notifier.notify(STOPPING=1, STATUS="stopping")
        zeroed = self._zero_motors("shutdown")
        self._keep_estop()  # a release since the last tick
        self.commands.cancel_waiting("daemon shutting down")
        if self.bus is not None:
            if self._started:  # a daemon that never started (refused, port in use) says so
                self.announcer.end_of_run(why, zeroed, self.last_output)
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

    def _zero_motors(self, why: str) -> bool:
        """PWM 0 now if the link is up; whether the last PWM written is 0 (the link zeroes
        the motors at its own close too)."""
        link = self.link
        if link is None:
            return False
        if link.up:
            link.zero_motors(why)  # logged by _on_zero
        return link.last_pwm == (0, 0)

    def _on_zero(self, seq: int, why: str) -> None:
        self.sink.log("/serial/motor", {"seq": seq, "left": 0, "right": 0, "why": why},
                      _now_ns())

    # ------------------------------------------------------------------ parts

    def _start_sink(self) -> None:
        cfg = self.settings.log
        if not cfg.enabled:
            self.sink = NullLogSink("disabled in config")
            return
        # ticks count from 1
        sink = start_log_sink(self.settings, self._event, self._state_record(1))
        self.sink = sink
        self.outputs.append(LogOutput(sink))
        handler = McapLogHandler(sink, level=logging.INFO)
        handler._robotd_sink = True  # type: ignore[attr-defined]
        handler.addFilter(LIBRARY_LOG_RATE)
        logging.getLogger().addHandler(handler)
        self.sink.log("/config", {"revision": 0, "config": as_plain(self.settings)}, _now_ns())

    def _state_record(self, tick: int) -> list[tuple[str, dict[str, Any], int]]:
        """What a log file begins with: the controller's state before tick `tick`, from
        which `robotctl recompute` re-runs the file."""
        c = self.controller
        state = {"tick": tick, "params": c.params.model_dump(mode="json"),
                 "state": c.export_state()}
        return [("/control/state", state, _now_ns())]

    def _start_sim(self) -> None:
        s = self.settings.simulation
        if s.link_path is None:
            from robotd.sim.pty_support import SIM_DIR_PREFIX  # the sim only when used

            # the prefix its start-up sweep knows a killed daemon's directory by
            self._tmpdir = tempfile.TemporaryDirectory(prefix=SIM_DIR_PREFIX)
            link_path = Path(self._tmpdir.name) / "robot-base"
        else:
            link_path = Path(s.link_path)
        self.sim = start_sim(self.settings, link_path)
        self.port = self.sim.path

    def _keep_estop(self) -> None:
        """The latch on disk as the inbox has it (see robotd.estop_record); a failed write is
        said once, until one succeeds."""
        failed_before = self.estop_record.error is not None
        if not self.estop_record.keep(self.inbox.estop_state) and not failed_before:
            self._event("fault", f"cannot keep the e-stop latch in {self.estop_record.error}: "
                        "a restart would forget it", data={"source": "estop"})

    def _make_link(self) -> Link:
        s = self.settings.serial
        return Link(
            self.port,
            baudrate=s.baud,
            backoff_max=s.reconnect_interval,
            configure=Configure(telemetry_period_ms=s.telemetry_period_ms,
                                watchdog_ms=s.watchdog_ms),
            batch=batch_request(s, self.settings.controller.period),
            on_state=self._on_link_state,
            on_telemetry=self._on_telemetry,
            on_event=self._on_link_event,
            on_zero=self._on_zero,
        )

    # ------------------------------------------------------------------ events and records

    def _record(self, topic: str, payload: Mapping[str, Any]) -> None:
        self.sink.log(topic, payload, _now_ns())

    def _on_inbound(self, items: list[Any]) -> None:
        assert self.zenoh is not None
        self.zenoh.on_inbound(items)

    def _on_link_state(self, up: bool, reason: str) -> None:
        self.samples.clear()  # a new connection's counts are not continuous with the old
        # The controller reports link_up/link_down too (it also watches telemetry freshness);
        # this event carries the link's own reason.
        self._event("link", reason, data={"up": up})

    def _on_link_event(self, kind: str, detail: str) -> None:
        self._event(kind, detail, data={"source": "link"})

    def _on_telemetry(self, sample: TelemetrySample) -> None:
        self.samples.add(sample)

    # ------------------------------------------------------------------ the control loop

    async def _control_loop(self) -> None:
        """The ticker's life: ticks until cancelled; a tick that raises fails this task."""
        failed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def on_deadline(now: float) -> None:
            try:
                self._on_deadline(now)
            except (KeyboardInterrupt, SystemExit):
                ticker.stop()
                raise
            except BaseException as exc:  # a CancelledError from a bug too: no ticks, no run
                ticker.stop()
                failed.set_exception(exc if isinstance(exc, Exception)
                                     else RuntimeError(f"the tick raised {exc!r}"))

        self.ticker = ticker = DeadlineTicker(self.settings.controller.period, on_deadline)
        ticker.start()
        try:
            await failed
        finally:
            ticker.stop()
            self._zero_motors("control loop ended")

    def _on_deadline(self, start: float) -> None:
        self.tick(start)
        self.work.add(time.monotonic() - start)  # the loop's clock is time.monotonic
        if not self._ready:
            # Until a datagram goes out: a full notify queue at boot had lost READY=1 for
            # good, and systemd killed the unit at TimeoutStartSec.
            sent = self.notifier.notify(READY=1, STATUS="ticking")
            self._ready = sent or not self.notifier.enabled
        watchdog = self.notifier.watchdog_seconds
        if watchdog is not None and start >= self._next_watchdog:
            self.notifier.notify(WATCHDOG=1)
            self._next_watchdog = start + watchdog / 2

    def tick(self, now: float) -> None:
        """One tick of the shell: inputs -> ``Controller.tick`` -> motors -> every adapter."""
        assert self.link is not None and self.ticker is not None
        if self.sink.rotation_due():  # a new log file begins here, with the state
            self.sink.rotate(self._state_record(self.ticker.ticks))
        link = self.link
        if self.zenoh is not None:
            self.zenoh.before_tick()
        self._keep_estop()  # a release (a latch was kept when it came)
        got = self.samples.take()
        params = self.commands.take_params()
        if params is not None:
            # The inbox arbitrates sources with the deadman the controller holds from this
            # tick on (it had kept the start-up one: a lower source took over a live stream);
            # before its take, which forgets the streams whose deadman expired.
            self.inbox.params = dataclasses.replace(self.inbox.params,
                                                    default_timeout=params.cmd_timeout)
        batch = self.inbox.take(now)
        for notice in batch.notices:
            if notice.key is not None:  # a refusal: counted and announced as at submission
                self.commands.reject(notice.source or "", notice.key, notice.text)
        tick_in = core.TickInput(
            now=now, telemetry=got.telemetry, earlier=got.earlier, link_up=link.up,
            commands=batch.commands,
            params=params, firmware_applying=link.firmware_report.applying, epoch=got.epoch,
        )
        out = self.controller.tick(tick_in)
        self.last_output = out
        if self.wiring is not None:
            self.wiring.on_tick(out, params)
        seq = link.send_motor(out.pwm_left, out.pwm_right) if link.up else None
        truth = None
        if self.sim is not None:
            true = self.sim.truth()
            truth = Pose(true.x, true.y, true.theta)
        snap = build_snapshot(_now_ns(), self.ticker.ticks, tick_in, out, seq,
                              self.inbox.estop_state, truth, serial=got.serial)
        for adapter in self.outputs:
            adapter.on_tick(snap)
        self.controller_rejected += sum(ev.kind == "rejected" for ev in out.events)
        self.announcer.tick_events(batch, out, now)
        if params is not None:
            self.commands.params_applied()

    # ------------------------------------------------------------------ health

    async def _status_loop(self) -> None:
        period = self.settings.status.period
        while True:
            await asyncio.sleep(period)
            report_suppressed(log)
            status = self.status()
            for adapter in self.outputs:
                adapter.on_status(status)
            if self._ready:
                self.notifier.notify(STATUS=status_line(status))

    def status(self) -> dict[str, Any]:
        return status_payload(
            settings=self.settings, started=self.started, port=self.port,
            sim=self.sim is not None, commands=self.commands, sink=self.sink, link=self.link,
            bus=self.bus, ticker=self.ticker, work=self.work, out=self.last_output,
            controller_rejected=self.controller_rejected,
        )
