"""The serial link's policy as a sans-I/O state machine: what to send, when, and what it means.

``LinkSession`` holds everything the host decides about the device (spec
``schemas/serial-protocol.md`` §5): the handshake (HelloRequest re-sent until a Hello, a stale
boot Hello confirmed by a reply, the version check), requests matched to their Ack/Error by
sequence number, the loss of telemetry, device reboots (``RebootWatch``), and whether the
firmware applies the host's commands (``FirmwareWatch``). It performs no I/O and reads no
clock: the shell (``robotd.link``) passes bytes and the time in, and carries out the returned
actions (``robotd.protocol.actions``) in order.

Transport events come in as ``opening``, ``open_failed``, ``connected``, ``receive``/
``on_frame``, ``disconnected`` and ``closed``; the shell calls ``on_timer`` by
``next_deadline``.
"""

from __future__ import annotations

from . import describe
from .actions import (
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
)
from .firmware import FirmwareReport, FirmwareWatch
from .framing import DELIMITER, Frame, encode_raw, trusted_frame
from .messages import (
    DEFAULT_TELEMETRY_PERIOD_MS,
    DEFAULT_WATCHDOG_MS,
    MAX_BATCH,
    PROTOCOL_VERSION,
    TELEMETRY_PERIOD_MS_RANGE,
    Ack,
    Capability,
    Configure,
    ConfigureBatch,
    Error,
    ErrorCode,
    Hello,
    HelloRequest,
    Message,
    MessageType,
    MotorCommand,
    Telemetry,
    TelemetryBatch,
)
from .reboots import RebootWatch
from .receiver import Receiver
from .requests import Pending, PendingRequests, Request


class LinkSession:
    """One link's policy over its whole life (all connections)."""

    def __init__(
        self,
        port: str,
        *,
        configure: Configure | None = None,
        batch: ConfigureBatch | None = None,
        handshake_timeout: float = 0.5,
        handshake_deadline: float = 5.0,
        loss_timeout: float = 0.5,
        request_timeout: float = 0.5,
        report_samples: int = 2,
    ) -> None:
        for name, value in (
            ("handshake_timeout", handshake_timeout),
            ("handshake_deadline", handshake_deadline),
            ("loss_timeout", loss_timeout),
            ("request_timeout", request_timeout),
        ):
            if not value > 0:
                raise ValueError(f"Link {name} must be > 0 s, got {value!r}")
        self.port = port
        self.configure_on_connect = configure
        self.batch_on_connect = batch  # asked for when the device has TELEMETRY_BATCH
        self.handshake_timeout = handshake_timeout
        self.handshake_deadline = handshake_deadline
        self.loss_timeout = loss_timeout
        self.request_timeout = request_timeout
        self.counters = LinkCounters()
        self._receiver = Receiver(self.counters)
        self.state = LinkState.CLOSED
        self.reason = "not started"
        self.last_error: str | None = None  # the most recent failure, for status
        self.hello: Hello | None = None  # the device's last good Hello
        # The newest Hello of any protocol version (over all connections), for display only:
        # during a version mismatch it names the firmware to reflash. The link's logic reads
        # ``hello``, the compatible device's.
        self.seen_hello: Hello | None = None
        self._firmware = FirmwareWatch(report_samples)
        self._reported_up: bool | None = None
        self._tx_seq = 0
        self._requests = 0
        self._reboots = RebootWatch()
        self._connected = False
        self._new_connection()

    def _new_connection(self) -> None:
        self._receiver.reset()
        self._pending = PendingRequests()
        self._may_drive = False  # up on this connection with a compatible device
        self._last_hello: Hello | None = None  # newest Hello on this connection
        self._mismatch_error = False  # the device answered Error VERSION_MISMATCH
        self._confirm_at: float | None = None  # re-asked after a boot Hello; decide by then
        self._retry_at = 0.0
        self._give_up_at = 0.0
        self._delivered = False  # a sample was delivered on this connection
        self._last_rx = 0.0
        self._adopt(DEFAULT_TELEMETRY_PERIOD_MS, DEFAULT_WATCHDOG_MS)
        self._frame_period = 0.0  # batches off (the device's boot default)
        self._firmware.forget_commands()
        self._reboots.new_connection()

    def _adopt(self, telemetry_period_ms: int, watchdog_ms: int) -> None:
        """The device runs these settings: loss detection and the firmware watch follow them
        (a hostile period cannot stretch the loss timeout beyond the valid range)."""
        lo, hi = TELEMETRY_PERIOD_MS_RANGE
        self._telemetry_period = min(max(telemetry_period_ms, lo), hi) / 1000
        self._watchdog = watchdog_ms / 1000
        self.in_force = (telemetry_period_ms, watchdog_ms)  # ms: what the device runs now

    # ------------------------------------------------------------------ reading
    @property
    def up(self) -> bool:
        return self.state is LinkState.UP

    @property
    def firmware_report(self) -> FirmwareReport:
        return self._firmware.report(self.counters.device_reboots)

    @property
    def loss_after(self) -> float:
        """Telemetry silence that is a loss: never shorter than 3 telemetry periods, nor, with
        batches, 1.5 times the longest gap the device may leave between two (spec §3)."""
        batch_gap = max(2 * self._frame_period, MAX_BATCH * self._telemetry_period)
        return max(self.loss_timeout, 3 * self._telemetry_period,
                   1.5 * batch_gap if self.batching else 0.0)

    @property
    def batching(self) -> bool:
        """The device sends TelemetryBatch frames (it acknowledged our ConfigureBatch)."""
        return self._frame_period > 0

    @property
    def next_deadline(self) -> float | None:
        """When ``on_timer`` must run next (host time), or None while nothing is due."""
        times = self._pending.deadlines()
        if self.state is LinkState.HANDSHAKE:
            times += [self._retry_at, self._give_up_at]
            if self._confirm_at is not None:
                times.append(self._confirm_at)
        elif self.state is LinkState.UP:
            times.append(self._last_rx + self.loss_after)
        return min(times) if times else None

    # ------------------------------------------------------------------ transport events
    def opening(self, now: float) -> list[Action]:
        return self._set(LinkState.CONNECTING, f"opening {self.port}", report=False)

    def open_failed(self, reason: str, now: float) -> list[Action]:
        self.counters.open_failures += 1
        return self._set(LinkState.DOWN, reason)

    def connected(self, now: float) -> list[Action]:
        """The port is open: say hello. A leading 0x00 ends whatever partial frame the device
        holds (spec §2)."""
        self._new_connection()
        self._connected = True
        self._give_up_at = now + self.handshake_deadline
        self._retry_at = now + self.handshake_timeout
        actions = self._set(LinkState.HANDSHAKE, "waiting for Hello", report=False)
        return [*actions, Send(DELIMITER), self._send(HelloRequest(PROTOCOL_VERSION))]

    def disconnected(self, reason: str, now: float) -> list[Action]:
        """The port is closed (error, device gone, or after our own Close)."""
        if not self._connected:
            return []
        actions = self._end_connection()
        if self.state is LinkState.UP:
            self.counters.losses += 1
            actions += self._set(LinkState.DOWN, reason)
        elif self.state is LinkState.HANDSHAKE:
            self.counters.handshake_failures += 1
            actions += self._set(LinkState.DOWN, f"port closed during handshake: {reason}")
        return actions

    def closed(self) -> list[Action]:
        """The link is stopped for good."""
        return [*self._end_connection(), *self._set(LinkState.CLOSED, "closed")]

    def receive(self, data: bytes, now: float) -> list[Action]:
        """Device bytes, any chunking; never raises."""
        frames = self._receiver.feed(data)
        actions: list[Action] = []
        for frame in frames:
            actions += self.on_frame(frame, now)
        return actions

    def on_frame(self, frame: Frame, now: float) -> list[Action]:
        """One good frame from the device."""
        seen = self._receiver.track(frame)
        if seen == "repeat":
            return []
        boot = seen == "boot"
        msg = frame.message
        if isinstance(msg, Telemetry):
            return self._telemetry(frame, msg, now)
        if isinstance(msg, TelemetryBatch):
            return self._telemetry(frame, msg.newest(), now, msg.samples()[:-1])
        if isinstance(msg, Hello):
            return self._hello(msg, boot, now)
        if isinstance(msg, Ack):
            return self._answer(msg.acked_type, msg.acked_seq, msg, None)
        if isinstance(msg, Error):
            return self._error(msg, now)
        return []  # Pong (never asked for) or a host->device type echoed back: nothing to do

    def on_timer(self, now: float) -> list[Action]:
        actions: list[Action] = []
        for p in self._pending.expired(now):
            error = f"no answer to {type(p.message).__name__} within {self.request_timeout} s"
            actions.append(self._failed(p, error))
        if self.state is LinkState.HANDSHAKE:
            if self._confirm_at is not None and now >= self._confirm_at:
                return actions + self._decide(now)
            if now >= self._give_up_at:
                if self._mismatch_error:
                    return actions + self._incompatible(self._last_hello)
                self.counters.handshake_failures += 1
                msg = f"no Hello from {self.port} within {self.handshake_deadline} s"
                return [
                    *actions,
                    Report("handshake_timeout", msg),
                    *self._set(LinkState.DOWN, msg),
                    Close(msg),
                ]
            if now >= self._retry_at:
                # Re-ask: an Uno reboots when the port opens and is deaf for about 1 s.
                self._retry_at = now + self.handshake_timeout
                actions.append(self._send(HelloRequest(PROTOCOL_VERSION)))
        elif self.state is LinkState.UP:
            silent = now - self._last_rx
            if silent >= self.loss_after:
                self.counters.losses += 1
                reason = f"telemetry silent for {silent:.2f} s (loss timeout {self.loss_after} s)"
                actions += [*self._set(LinkState.DOWN, reason), Close(reason)]
        return actions

    # ------------------------------------------------------------------ host requests
    def motor(self, left: int, right: int, now: float) -> list[Action]:
        """A MotorCommand if the link is up (else counted as dropped and nothing is sent)."""
        message = MotorCommand(left=left, right=right)  # ValueError if not int16: a caller bug
        if self.state is not LinkState.UP:
            self.counters.writes_dropped += 1
            return []
        return [self._motor(message, now)]

    def zero_motors(self, now: float) -> list[Action]:
        """PWM 0 now, while the port is open and the device is one we may drive (also in the
        moment between our own Close and the port closing)."""
        if not (self._connected and self._may_drive):
            return []
        return [self._motor(MotorCommand(left=0, right=0), now)]

    def configure(self, message: Configure, now: float) -> tuple[int, list[Action]]:
        """Ask the device for a telemetry period and watchdog; answered by a ``Resolve`` with
        the returned request number (Ack, or an error: refused, no answer, link down)."""
        self._requests += 1
        request = self._requests
        if self.state is not LinkState.UP:
            error = f"link is {self.state.value}: cannot send Configure"
            return request, [Resolve(request, None, error)]
        return request, [self._request(message, request, now)]

    # ------------------------------------------------------------------ internals
    def _send(self, message: Message) -> Send:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) % 256
        # encode() without its checks: the message is ours, the seq counted modulo 256
        return Send(encode_raw(message.TYPE, seq, message.pack()), trusted_frame(seq, message))

    def _motor(self, message: MotorCommand, now: float) -> Send:
        send = self._send(message)
        assert send.frame is not None
        self._firmware.sent(send.frame.seq, message.left, message.right, now)
        return send

    def _request(self, message: Request, request: int | None, now: float) -> Send:
        send = self._send(message)
        assert send.frame is not None
        self._pending.add(send.frame.seq, Pending(request, message, now + self.request_timeout))
        return send

    def _failed(self, p: Pending, error: str) -> Action:
        if p.request is None:
            return Report("configure_rejected", error)
        return Resolve(p.request, None, error)

    def _end_connection(self) -> list[Action]:
        self._connected = False
        self._may_drive = False
        return [self._failed(p, "link lost") for p in self._pending.clear()
                if p.request is not None]

    def _set(self, state: LinkState, reason: str, *, report: bool = True) -> list[Action]:
        self.state, self.reason = state, reason
        if report and state is not LinkState.UP:
            self.last_error = reason
        up = state is LinkState.UP
        # Changes of up-ness are reported (and the first failure after start), not every
        # retry; each failure is still in last_error, and mismatches/timeouts are events too.
        if report and self._reported_up is not up:
            self._reported_up = up
            return [StateChanged(up, reason)]
        return []

    def _hello(self, msg: Hello, boot: bool, now: float) -> list[Action]:
        if self.state is LinkState.HANDSHAKE:
            self._last_hello = self.seen_hello = msg
            actions: list[Action] = []
            if boot and self._reboots.has_baseline:
                # A reconnect's (an Uno resets as its port opens): its version may be stale, not
                # its news, as the old connection read every byte before its last sample.
                actions += self._rebooted("boot Hello on reconnecting", now, resend=False)
            if boot and self._confirm_at is None:
                # A boot Hello may be stale (buffered before a reflash or a reboot): ask once
                # more and prefer the reply, which proves what answers now.
                self._confirm_at = now + self.handshake_timeout
                # A boot Hello near the deadline still gets its wait: the deadline is for no
                # Hello at all, and one is held.
                self._give_up_at = max(self._give_up_at, self._confirm_at)
                return [*actions, self._send(HelloRequest(PROTOCOL_VERSION))]
            return actions + self._decide(now)
        if self.state is not LinkState.UP:
            return []
        self._last_hello = self.seen_hello = msg
        if msg.protocol_version != PROTOCOL_VERSION:
            # Reflashed under us with another protocol: drop; the next handshake re-checks.
            self.counters.device_reboots += 1
            return self._incompatible(msg, "device rebooted: ")
        self.hello = msg
        if boot:  # only a boot Hello means a reboot; the others are replies
            return self._rebooted("boot Hello", now, resend=True)
        return []

    def _decide(self, now: float) -> list[Action]:
        """End of the handshake: the newest Hello wins."""
        hello = self._last_hello
        self._confirm_at = None
        if hello is None or hello.protocol_version != PROTOCOL_VERSION or self._mismatch_error:
            return self._incompatible(hello)
        self.hello = hello
        self._adopt(hello.telemetry_period_ms, hello.watchdog_ms)
        self.counters.connects += 1
        if self.counters.connects > 1:
            self.counters.reconnects += 1
        self._last_rx = now
        self._may_drive = True
        asked = self.configure_on_connect
        asking = "" if asked is None or asked.telemetry_period_ms == hello.telemetry_period_ms \
            or not hello.capabilities & Capability.CONFIGURE \
            else f" (its default; asking {asked.telemetry_period_ms} ms)"
        actions = self._set(
            LinkState.UP,
            f"connected to {self.port}: firmware {hello.fw_major}.{hello.fw_minor}."
            f"{hello.fw_patch}, protocol {hello.protocol_version}, telemetry every "
            f"{hello.telemetry_period_ms} ms{asking}",
        )
        return actions + self._configure_requests(now)

    def _configure_requests(self, now: float) -> list[Action]:
        """The settings asked for on connect and after a reboot (spec §5.2, §5.4)."""
        actions: list[Action] = []
        hello = self.hello
        if self.configure_on_connect is not None and hello is not None:
            if hello.capabilities & Capability.CONFIGURE:
                actions.append(self._request(self.configure_on_connect, None, now))
            else:  # spec §6: senders check capabilities first (it answered UNKNOWN_TYPE)
                actions.append(Report(
                    "configure_unsupported",
                    f"the device cannot be configured (no CONFIGURE capability): it samples "
                    f"every {hello.telemetry_period_ms} ms with a {hello.watchdog_ms} ms "
                    "watchdog, whatever robotd's [serial] asks"))
        if (
            self.batch_on_connect is not None
            and hello is not None
            and hello.capabilities & Capability.TELEMETRY_BATCH
        ):
            actions.append(self._request(self.batch_on_connect, None, now))
        return actions

    def _incompatible(self, hello: Hello | None, prefix: str = "") -> list[Action]:
        """The device speaks another protocol: never drive it, retry only slowly (spec §5)."""
        c = self.counters
        c.version_mismatches += 1
        if self.state is LinkState.UP:
            c.losses += 1
        else:
            c.handshake_failures += 1
        self._may_drive = False
        msg = describe.version_mismatch(self.port, hello)
        reason = prefix + msg
        return [
            Report("version_mismatch", msg),
            *self._set(LinkState.VERSION_MISMATCH, reason),
            Close(reason, incompatible=True),
        ]

    def _error(self, msg: Error, now: float) -> list[Action]:
        self.counters.device_errors += 1
        detail = describe.rejected(msg)
        if self.state is not LinkState.VERSION_MISMATCH:  # that one's text names the versions
            self.last_error = detail
        actions: list[Action] = [Report("device_error", detail)]
        actions += self._answer(msg.rejected_type, msg.rejected_seq, None, detail)
        if (
            msg.rejected_type == MessageType.HELLO_REQUEST
            and msg.code == ErrorCode.VERSION_MISMATCH
        ):
            self._mismatch_error = True  # in the handshake the Hello decides (it names versions)
            if self.state is LinkState.UP:
                # We went up on a stale Hello; the device disagrees: drop, handshake again.
                # The Hello held is the one we went up on, in our version: it names nothing.
                hello = self._last_hello
                stale = hello is None or hello.protocol_version == PROTOCOL_VERSION
                actions += self._incompatible(None if stale else hello)
        return actions

    def _answer(self, type_: int, seq: int, ack: Ack | None, error: str | None) -> list[Action]:
        """An Ack or Error for the request sent with `seq`, matched on seq and type."""
        p = self._pending.answered(type_, seq)
        if p is None:
            if ack is not None:
                self.counters.acks_unmatched += 1
            return []
        if error is not None:
            return [self._failed(p, error)]
        if isinstance(p.message, ConfigureBatch):
            self._frame_period = p.message.frame_period_ms / 1000
            return []
        self._adopt(p.message.telemetry_period_ms, p.message.watchdog_ms)
        return [] if p.request is None else [Resolve(p.request, ack)]

    def _telemetry(
        self, frame: Frame, t: Telemetry, now: float, earlier: tuple[tuple[int, int, int], ...] = ()
    ) -> list[Action]:
        if self.state is not LinkState.UP:
            return []  # stale or pre-handshake: not for the control loop
        self._last_rx = now
        actions: list[Action] = []
        why = self._reboots.check(t, now)
        if why is not None:
            # On a connection's first sample the handshake already said hello and configured.
            actions += self._rebooted(why, now, resend=self._delivered)
        self._delivered = True
        actions.append(Deliver(self._reboots.sample(frame.seq, t, now, earlier)))
        verdict = self._firmware.observe(t, now, self._watchdog)
        if verdict is not None:
            kind = "firmware_applying" if verdict.applying else "firmware_not_applying"
            actions.append(Report(kind, verdict.detail))
        return actions

    def _rebooted(self, why: str, now: float, *, resend: bool) -> list[Action]:
        """The device restarted: counts from 0, default settings. Say hello again (clears
        JUST_BOOTED) and re-send the configuration (spec §5.4)."""
        self.counters.device_reboots += 1
        self._reboots.rebooted()
        self._firmware.forget_commands()
        actions: list[Action] = [
            Report("device_rebooted", f"{why} from {self.port}: counts restarted from 0"),
            Rebooted(why, self.counters.device_reboots),
        ]
        if resend:
            # What was asked of the device before it restarted is not coming: the session's own
            # requests are asked again below (their timeout had reported a rejection of
            # settings the device then ran), a caller's fail.
            actions += [self._failed(p, "device rebooted") for p in self._pending.clear()
                        if p.request is not None]
            self._adopt(DEFAULT_TELEMETRY_PERIOD_MS, DEFAULT_WATCHDOG_MS)
            self._frame_period = 0.0
            actions.append(self._send(HelloRequest(PROTOCOL_VERSION)))
            actions += self._configure_requests(now)
        return actions

