"""The asyncio serial link to the robot base: the port (``serial_port``), timers, futures.

``Link.run()`` is one task of the daemon's TaskGroup: it opens the port, feeds every byte and
every timer expiry to the sans-I/O ``LinkSession`` (``robotd.protocol.session``, which decides
the handshake, version check, loss, reboots and what the firmware's telemetry means), carries
out the actions it returns, and reopens the port with backoff when the connection ends. It
never returns until cancelled. It holds no policy and no control logic.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
import time
from collections.abc import Callable, Iterable
from typing import Any, NoReturn

import serial

from robotd.protocol import BAUD, Ack, Configure, ConfigureBatch, Hello, MotorCommand
from robotd.protocol.actions import (
    Action,
    Close,
    Deliver,
    LinkCounters,
    LinkState,
    Rebooted,
    Report,
    Resolve,
    Send,
    StateChanged,
    TelemetrySample,
)
from robotd.protocol.firmware import FirmwareReport
from robotd.protocol.session import LinkSession
from robotd.serial_port import SerialPort

__all__ = ["Link", "LinkCounters", "LinkError", "LinkState", "TelemetrySample"]

log = logging.getLogger(__name__)


class LinkError(Exception):
    """A request to the device failed (link down, timeout, or the device answered Error)."""


StateCallback = Callable[[bool, str], None]
TelemetryCallback = Callable[[TelemetrySample], None]
EventCallback = Callable[[str, str], None]
ZeroCallback = Callable[[int, str], None]
"""A zero MotorCommand sent outside a tick: its seq and why (the log's /serial/motor)."""


class Link:
    """Serial link to the base. Create it, run ``run()`` as a task, read telemetry, send PWM.

    Callbacks run on the event loop and must not block; an exception in one is logged, never
    fatal to the link. ``on_event(kind, detail)`` gets the kinds of
    ``robotd.protocol.actions.EVENT_KINDS`` (``on_state`` carries the ``link`` up/down ones).
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = BAUD,
        handshake_timeout: float = 0.5,
        handshake_deadline: float = 5.0,
        mismatch_retry: float = 5.0,
        loss_timeout: float = 0.5,
        backoff_initial: float = 0.1,
        backoff_max: float = 2.0,
        request_timeout: float = 0.5,
        configure: Configure | None = None,
        batch: ConfigureBatch | None = None,
        on_state: StateCallback | None = None,
        on_telemetry: TelemetryCallback | None = None,
        on_event: EventCallback | None = None,
        on_zero: ZeroCallback | None = None,
    ) -> None:
        for name, value in (
            ("mismatch_retry", mismatch_retry),
            ("backoff_initial", backoff_initial),
            ("backoff_max", backoff_max),
        ):
            if not value > 0:
                raise ValueError(f"Link {name} must be > 0 s, got {value!r}")
        self.session = LinkSession(
            port,
            configure=configure,
            batch=batch,
            handshake_timeout=handshake_timeout,
            handshake_deadline=handshake_deadline,
            loss_timeout=loss_timeout,
            request_timeout=request_timeout,
        )
        self.port = port
        self.baudrate = baudrate
        self.mismatch_retry = mismatch_retry
        self.backoff_initial = backoff_initial
        self.backoff_max = max(backoff_max, backoff_initial)
        self.on_state = on_state
        self.on_telemetry = on_telemetry
        self.on_event = on_event
        self.on_zero = on_zero
        self._latest: TelemetrySample | None = None
        self._transport: SerialPort | None = None
        self._futures: dict[int, asyncio.Future[Ack]] = {}
        self._close: Close | None = None  # the session ended this connection
        self._wake: asyncio.Future[None] | None = None  # cut the current timer wait short
        self._waiting_until: float | None = None  # deadline of the current timer wait
        self._run_task: asyncio.Task[Any] | None = None
        self.last_pwm: tuple[int, int] | None = None
        """The channels' PWM of the last MotorCommand written (None: none yet)."""

    # ------------------------------------------------------------------ reading
    @property
    def up(self) -> bool:
        return self.session.up

    @property
    def state(self) -> LinkState:
        return self.session.state

    @property
    def reason(self) -> str:
        return self.session.reason

    @property
    def last_error(self) -> str | None:
        return self.session.last_error

    @property
    def batching(self) -> bool:
        """The device sends every sample of a control period in one TelemetryBatch."""
        return self.session.batching

    @property
    def hello(self) -> Hello | None:
        """What the device said in its last good Hello."""
        return self.session.hello

    @property
    def in_force(self) -> tuple[int, int]:
        """(telemetry period, watchdog) in ms the device runs: its Hello's, then the
        Configure it acknowledged."""
        return self.session.in_force

    @property
    def seen_hello(self) -> Hello | None:
        """The device's newest Hello of any protocol version (for display: during a version
        mismatch it names the firmware to reflash); ``hello`` is the compatible device's."""
        return self.session.seen_hello

    @property
    def counters(self) -> LinkCounters:
        return self.session.counters

    @property
    def firmware_report(self) -> FirmwareReport:
        """Whether the firmware applies our commands, from its own telemetry (last known)."""
        return self.session.firmware_report

    def latest_telemetry(self) -> TelemetrySample | None:
        """The newest telemetry of the current connection (None before the first)."""
        return self._latest

    # ------------------------------------------------------------------ writing
    def send_motor(self, left: int, right: int) -> int | None:
        """Write a MotorCommand; returns its seq, or None if the link is not up (counted)."""
        if not self._writable():
            MotorCommand(left=left, right=right)  # ValueError if not int16: a caller bug
            self.counters.writes_dropped += 1
            return None
        seq = self._apply_send(self.session.motor(left, right, time.monotonic()))
        if seq is not None:
            self.last_pwm = (left, right)
        return seq

    def zero_motors(self, why: str) -> int | None:
        """The one way the motors are stopped by command: PWM 0 now if the port is open and the
        device may be driven (the firmware watchdog is the backup). Returns the seq or None."""
        if not self._writable():
            return None
        seq = self._apply_send(self.session.zero_motors(time.monotonic()))
        if seq is not None:
            self.last_pwm = (0, 0)
            log.info("motors zeroed (%s), MotorCommand seq %d", why, seq)
            if self.on_zero is not None:  # the link's own (a loss, its close) are logged too
                self.on_zero(seq, why)
        return seq

    async def configure(self, telemetry_period_ms: int, watchdog_ms: int) -> Ack:
        """Change the device's telemetry period and watchdog; LinkError if it refuses."""
        msg = Configure(telemetry_period_ms=telemetry_period_ms, watchdog_ms=watchdog_ms)
        request, actions = self.session.configure(msg, time.monotonic())
        fut: asyncio.Future[Ack] = asyncio.get_running_loop().create_future()
        self._futures[request] = fut
        try:
            self._apply(actions)
            return await fut  # the session's request timeout resolves it too
        finally:
            self._futures.pop(request, None)

    # ------------------------------------------------------------------ lifecycle
    async def run(self) -> NoReturn:
        """Connect, keep connected, reconnect; until cancelled (which closes the port)."""
        delay = self.backoff_initial
        self._run_task = asyncio.current_task()
        try:
            while True:
                was_up, incompatible = await self._connection()
                if was_up:  # lost after being up: retry soon
                    delay = self.backoff_initial
                # Incompatible firmware: retry slowly, never spin reconnecting (spec §5).
                await self._backoff(max(delay, self.mismatch_retry) if incompatible else delay)
                delay = min(delay * 2, self.backoff_max)
        finally:
            self._shutdown("link stopped")
            self._apply(self.session.closed())

    async def close(self) -> None:
        """Stop the motors if connected, close the port, and end run() (its task is cancelled)."""
        self._shutdown("link closed")
        task = self._run_task
        if task is not None and task is not asyncio.current_task() and not task.done():
            task.cancel()
            await asyncio.wait({task})  # our own cancellation still propagates
        self._apply(self.session.closed())

    # ------------------------------------------------------------------ internals
    async def _connection(self) -> tuple[bool, bool]:
        """One connection's life: (was it up, was the device incompatible)."""
        self._apply(self.session.opening(time.monotonic()))
        try:
            port = SerialPort(self.port, self.baudrate, self._on_data)
        except (OSError, serial.SerialException, ValueError, termios.error) as e:
            # termios.error is no OSError: pyserial's open raises it when the tty hangs up
            # during its set-up (a USB unplug as it reconnects)
            reason = open_failure(self.port, e)
            self._apply(self.session.open_failed(reason, time.monotonic()))
            return False, False
        self._transport = port
        self._latest = None
        self._close = None
        with contextlib.suppress(serial.SerialException, OSError, termios.error):
            port.serial.reset_input_buffer()
        connects = self.counters.connects
        try:
            self._apply(self.session.connected(time.monotonic()))
            reason = await self._serve(port.lost)
        except BaseException:
            self._shutdown("link stopped")  # cancelled: zero while the port is still open
            raise
        # A loss the session decided (silence) stops the motors; a dead port cannot.
        self._shutdown(reason)
        self._apply(self.session.disconnected(reason, time.monotonic()))
        close, self._close = self._close, None
        return self.counters.connects > connects, close is not None and close.incompatible

    async def _serve(self, lost: asyncio.Future[Exception | None]) -> str:
        """Run the session's timers until the port is lost or the session closes; the reason."""
        loop = asyncio.get_running_loop()
        while self._close is None:
            # Sleep until the session's next deadline (the loss deadline moves on with each
            # Telemetry, so while it flows this wakes once per loss timeout, not per frame).
            deadline = self.session.next_deadline
            self._wake = loop.create_future()
            self._waiting_until = deadline
            timeout = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            await asyncio.wait({lost, self._wake}, timeout=timeout)
            if lost.done():
                return self._lost_reason(lost.result())
            if self._close is None:
                self._apply(self.session.on_timer(time.monotonic()))
        return self._close.reason

    def _lost_reason(self, exc: Exception | None) -> str:
        if not os.path.exists(self.port):
            return f"device vanished ({self.port} is gone)"
        return f"port error: {_short(exc)}" if exc else "port closed"

    async def _backoff(self, delay: float) -> None:
        """Sleep `delay`, but wake at once when the device path (re)appears."""
        deadline = time.monotonic() + delay
        existed = os.path.exists(self.port)
        while (remaining := deadline - time.monotonic()) > 0:
            await asyncio.sleep(min(0.05, remaining))
            exists = os.path.exists(self.port)
            if exists and not existed:
                return
            existed = exists

    def _on_data(self, data: bytes) -> None:
        self._apply(self.session.receive(data, time.monotonic()))

    def _writable(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def _apply_send(self, actions: list[Action]) -> int | None:
        """Carry out actions holding one Send; its seq if it was written."""
        seq = next((a.frame.seq for a in actions if isinstance(a, Send) and a.frame), None)
        self._apply(actions)
        return seq

    def _apply(self, actions: Iterable[Action]) -> None:
        sent = False
        for action in actions:
            if isinstance(action, Send):
                self._write(action)
                sent = True
            elif isinstance(action, Deliver):
                self._latest = action.sample
                if self.on_telemetry is not None:
                    self._safe(self.on_telemetry, action.sample)
            elif isinstance(action, StateChanged):
                log.debug("link %s: %s", self.state.value, action.reason)
                if not action.up:
                    self._latest = None  # of the connection that ended: not "the newest"
                if self.on_state is not None:
                    self._safe(self.on_state, action.up, action.reason)
            elif isinstance(action, Report):
                # DEBUG: the daemon's own event line carries it (each was in the journal twice)
                log.debug("link event %s: %s", action.kind, action.detail)
                if self.on_event is not None:
                    self._safe(self.on_event, action.kind, action.detail)
            elif isinstance(action, Resolve):
                self._resolve(action)
            elif isinstance(action, Rebooted):
                self._latest = None  # its counts belong to the device's previous life
            elif isinstance(action, Close):
                self._close = action
        # Wake the timer wait when the session's next deadline moved earlier (a request was
        # sent) or it closed the connection; later deadlines are picked up on waking. Only a
        # sent frame can move it earlier (telemetry moves the loss deadline later): the check
        # is skipped for the telemetry that comes every tick.
        wake = self._wake
        if wake is not None and not wake.done() and (sent or self._close is not None):
            deadline = self.session.next_deadline
            earlier = deadline is not None and (
                self._waiting_until is None or deadline < self._waiting_until
            )
            if earlier or self._close is not None:
                wake.set_result(None)

    def _resolve(self, action: Resolve) -> None:
        fut = self._futures.pop(action.request, None)
        if fut is None or fut.done():
            return
        if action.reply is not None:
            fut.set_result(action.reply)
        else:
            fut.set_exception(LinkError(action.error or "no reply"))

    def _write(self, send: Send) -> None:
        if not self._writable():
            return
        assert self._transport is not None
        self._transport.write(send.data)
        self.counters.bytes_tx += len(send.data)
        if send.frame is not None:
            self.counters.writes += 1

    def _shutdown(self, why: str) -> None:
        self.zero_motors(why)
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    @staticmethod
    def _safe(callback: Callable[..., Any], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:
            log.exception("link callback %r failed", callback)


def open_failure(port: str, exc: BaseException) -> str:
    """Why the port did not open, in words: a path that is no tty reads, in pyserial's,
    "Could not configure port: (25, 'Inappropriate ioctl for device')"."""
    if "Inappropriate ioctl" in str(exc):
        return (f"cannot open {port}: not a serial device (a regular file, a FIFO, /dev/null?); "
                "give the board's port, e.g. /dev/ttyACM0")
    return f"cannot open {port}: {_short(exc)}"


def _short(exc: BaseException | None) -> str:
    if exc is None:
        return "closed"
    return f"{type(exc).__name__}: {exc}"
