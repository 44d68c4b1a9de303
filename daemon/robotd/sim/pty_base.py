"""The I/O shell of the simulated base: a SimDevice behind a real pty.

Any program opens ``SimBase.path`` like ``/dev/ttyACM0``. In real-time mode a thread moves
bytes and time; in virtual mode nothing runs by itself and ``advance(dt)`` steps the world
(for deterministic tests). Every fd operation happens on the I/O thread (when it runs), so an
fd is never closed under a ``select`` and then reused by someone else.

Unplug powers the device off (the motors stop, the pty closes and its path vanishes); replug
makes a new pty (a new /dev/pts/N), points the stable symlink at it and boots the device, which
sends Hello with its counts reset, as a real USB-powered Arduino does. With ``reset_on_open``
the device also boots whenever a client opens the port, as an Uno does (DTR resets it).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import select
import threading
import time
import tty
from pathlib import Path

from robotd.protocol import PROTOCOL_VERSION
from robotd.protocol.messages import BAUD

from .device import DeviceCounters, GroundTruth, SimDevice
from .faults import ByteFaults
from .io_thread import IoThread
from .line import Line
from .plant import PlantParams, Pose
from .pty_support import (
    check_link_path,
    client_attached,
    idle_timeout,
    point_link,
    sweep_stale_sim_dirs,
)
from .wiring import Wiring

log = logging.getLogger(__name__)
_READ_SIZE = 4096
_RX_HELD = 256  # host bytes on the line at most: beyond, the host's writes wait in the pty
_GAP_US = 2_000_000  # a jump of the clock beyond this is time the host could not see
_GAP_CHUNK_US = 1_000_000  # ... skipped in chunks, the lock free between them


class SimBase(IoThread):
    """A simulated robot base on a pty.

    Args:
        params: plant parameters (motors, encoders, geometry).
        link_path: a stable symlink to create (e.g. ``<tmp>/robot-base``); it survives replug.
            Without it, ``path`` is the bare /dev/pts/N, which changes on replug.
        realtime: run in real time on a thread (``start()``), else step with ``advance(dt)``.
        seed: seed of the byte fault generators.
        wiring: how motors and encoders reach the MCU's channels (default: correctly).
        telemetry_batches: the firmware offers TelemetryBatch (1.1.0); False: as 1.0.0.
        reset_on_open: boot the device when a client opens the port (an Uno; the HIL harness
            does by default). Off by default: tests of "link lost, same device" need it off.
        start_mcu_us: the device clock at the start (a device up that long already).
        baud: the line's rate in real time: bytes take their time on the wire both ways
            (``line.Line``); the virtual clock does not pace.
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        link_path: str | os.PathLike[str] | None = None,
        realtime: bool = True,
        seed: int = 0,
        corrupt: float = 0.0,
        drop: float = 0.0,
        protocol_version: int = PROTOCOL_VERSION,
        wiring: Wiring | None = None,
        telemetry_batches: bool = True,
        reset_on_open: bool = False,
        start_mcu_us: int = 0,
        baud: int = BAUD,
    ) -> None:
        self.params = params or PlantParams()
        if link_path is not None and not os.fspath(link_path).strip():
            raise ValueError(f"the link path is empty ({os.fspath(link_path)!r}): give a file "
                             "name such as /tmp/robot-base")
        self.link_path = Path(link_path) if link_path is not None else None
        self.realtime = realtime
        self.device = SimDevice(
            self.params, protocol_version=protocol_version, wiring=wiring or Wiring(),
            telemetry_batches=telemetry_batches, start_mcu_us=start_mcu_us,
        )
        self.to_host = ByteFaults(corrupt=corrupt, drop=drop, seed=seed)
        self.to_device = ByteFaults(seed=seed + 1)
        self.tx_overflow = 0  # bytes lost because nobody read the pty and its buffer was full
        self._tx_pending = bytearray()  # virtual mode: output the pty could not take yet
        self._to_host_line = Line(baud, whole_frames=True)  # real time: the wire's rate
        self._to_device_line = Line(baud, capacity=_RX_HELD + _READ_SIZE)
        self.powered = False
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._pty_path: str | None = None
        self._reset_on_open = reset_on_open
        self._client = False  # a client has the pty open (known while the slave is released)
        IoThread.__init__(self)
        self._t0 = 0.0
        self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimBase:
        """Open the pty (and symlink); in real-time mode start the I/O thread."""
        if self._master is not None or self._thread is not None:
            raise RuntimeError("SimBase already started")
        if self.link_path is not None:  # what a SIGKILLed robotd --sim left behind
            for stale in sweep_stale_sim_dirs(self.link_path):
                log.info("removed %s: its simulated base has gone", stale)
        self._plug()
        self.powered = True
        if self.realtime:
            self._t0 = time.monotonic() - self.device.sim_us / 1e6
            self._thread = threading.Thread(target=self._run, name="sim-base", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close the pty, remove the symlink. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._stop.set()
            self._wake()
            self._thread.join(timeout=5)
            self._thread = None
        self._unplug()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> SimBase:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ paths and truth
    @property
    def path(self) -> str:
        """What a client opens: the stable symlink if any, else the current pty."""
        if self.link_path is not None:
            return str(self.link_path)
        if self._pty_path is None:
            raise RuntimeError("SimBase is not plugged in")
        return self._pty_path

    @property
    def pty_path(self) -> str | None:
        """The current /dev/pts/N, or None while unplugged."""
        return self._pty_path

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def snapshot(self) -> GroundTruth:
        """Thread-safe ground truth: pose, wheel angles/speeds, counts, PWM, flags."""
        with self._lock:
            return self.device.snapshot()

    def truth(self) -> Pose:
        """The true pose now (thread-safe, cheap enough for every tick)."""
        with self._lock:
            return self.device.truth()

    def pwm_history(self) -> list[tuple[float, int, int]]:
        """(sim time s, left, right) each time the applied PWM changed."""
        with self._lock:
            return list(self.device.pwm_history)

    def counters(self) -> DeviceCounters:
        with self._lock:
            return DeviceCounters(**vars(self.device.counters))

    # ------------------------------------------------------------------ faults
    def set_corruption(self, fraction: float, *, to_device: bool = False) -> None:
        """Corrupt this fraction of bytes sent to the host (or to the device)."""
        with self._lock:
            (self.to_device if to_device else self.to_host).set(corrupt=fraction)

    def set_drop(self, fraction: float, *, to_device: bool = False) -> None:
        with self._lock:
            (self.to_device if to_device else self.to_host).set(drop=fraction)

    def stall_telemetry(self, stalled: bool = True) -> None:
        """Keep answering requests but send no Telemetry (a hung MCU main loop)."""
        with self._lock:
            self.device.stall_telemetry = stalled

    def set_protocol_version(self, version: int, *, reboot: bool = True) -> None:
        """Flash firmware speaking another protocol version: by default the device reboots
        and announces it in its boot Hello (with reboot=False it just answers differently).
        Unplugged, it boots with it at the replug."""
        if not (isinstance(version, int) and 0 <= version <= 255):
            raise ValueError(f"protocol version must be 0..255 (one byte), got {version!r}")
        with self._lock:
            self.device.protocol_version = version
            if reboot and self.powered:
                self.device.boot()
        self._wake()

    def set_load(self, left: float, right: float) -> None:
        """Load torque on each wheel, N*m, opposing forward drive."""
        with self._lock:
            self.device.set_load(left, right)

    def reboot(self) -> None:
        """Reset the MCU: counts and clock restart, a new Hello is sent. Unplugged, it has no
        power: nothing happens (the replug boots it)."""
        with self._lock:
            if self.powered:
                self.device.boot()
        self._wake()

    def set_reset_on_open(self, on: bool = True) -> None:
        """From now on, boot the device (or not) whenever a client opens the port. A client
        that has it open now is not reset (to let a device run for a while before the first
        reset-on-open reconnect)."""

        def apply() -> None:
            self._reset_on_open = on
            if on and self._master is not None and self._slave is not None:
                self._release_slave()

        self._on_io(apply)

    def unplug(self) -> None:
        """Pull the USB cable: the pty closes, its path vanishes, the device powers off."""
        self._on_io(self._do_unplug)

    def replug(self) -> None:
        """Plug it back: a new pty at the same symlink; the device boots and says Hello."""
        self._on_io(self._do_replug)

    # ------------------------------------------------------------------ virtual clock
    def advance(self, dt: float) -> bytes:
        """Virtual mode: read pending host bytes, let `dt` pass, write the output.

        Returns the bytes the device sent (after faults), for tests that watch the wire.
        """
        if self.realtime:
            raise RuntimeError("advance() is for realtime=False; a real-time SimBase runs itself")
        self._watch_client()
        self._pump_input()
        with self._lock:
            self.device.advance(dt)
        return self._flush_output()

    # ------------------------------------------------------------------ internals
    def _plug(self) -> None:
        link = self.link_path
        if link is not None:
            check_link_path(link)
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # no echo, no line editing, 8-bit clean
            os.set_blocking(master, False)
            pty_path = os.ttyname(slave)
            if link is not None:
                point_link(link, pty_path)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave, self._pty_path = master, slave, pty_path
        if self._reset_on_open:
            self._release_slave()

    def _release_slave(self) -> None:
        """Close our own slave fd: then the master polls POLLHUP exactly while no client has
        the slave open (Linux sets TTY_OTHER_CLOSED at the slave's last close and clears it at
        its next open), which is how a client's open is seen. Termios (raw) stay with the pty.
        The price: the master reads EIO while no client is there (`_pump_input` allows it)."""
        assert self._master is not None and self._slave is not None
        os.close(self._slave)
        self._slave = None
        self._client = client_attached(self._master)

    @property
    def _watching(self) -> bool:  # clients' opens are seen: the slave is released
        return self._master is not None and self._slave is None

    def _watch_client(self) -> None:
        """A client that opened the port since the last look resets the device: it boots
        (Hello, clock and counts from 0); what it had not sent yet is lost with its RAM."""
        if not self._watching:
            return
        assert self._master is not None
        client = client_attached(self._master)
        if client and not self._client and self._reset_on_open:
            with self._lock:
                if self.powered:
                    self.device.take_output()
                    self.device.boot()
            self._tx_pending.clear()
            self._to_host_line.clear()
            self._to_device_line.clear()
        self._client = client

    def _unplug(self) -> None:
        link = self.link_path
        if link is not None and self._pty_path is not None:
            # Only our own link: another base may have taken the path since.
            with contextlib.suppress(OSError):
                if os.readlink(link) == self._pty_path:
                    link.unlink()
        # Our own slave fd is held open so the master never reads EIO while no client is
        # connected; closing the master removes /dev/pts/N and hangs up the client.
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._pty_path = None
        self._to_host_line.clear()
        self._to_device_line.clear()

    def _do_unplug(self) -> None:
        with self._lock:
            if self._master is None:
                return
            self._unplug()
            self.powered = False
            self.device.power_off()

    def _do_replug(self) -> None:
        with self._lock:
            if self._master is not None:
                return
            self._plug()
            self.powered = True
            self.device.take_output()
            self.device.boot()
        self._flush_output()

    def _pump_input(self, chunks: int | None = None) -> None:
        """Hand the host's bytes to the device: all there are, or at most `chunks` reads (the
        real-time thread takes one between two looks at the clock, as the firmware reads a
        budget a loop pass: a host flooding the pty had frozen the device's time)."""
        master = self._master
        if master is None:
            return
        while chunks is None or chunks > 0:
            if chunks is not None:
                chunks -= 1
            try:
                data = os.read(master, _READ_SIZE)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno == errno.EIO:  # no slave open: nothing to read
                    return
                raise
            if not data:
                return
            if self.realtime:  # on the wire: the device gets them at the line's rate
                self._to_device_line.put(data, self._sim_now_us())
                continue
            with self._lock:
                data = self.to_device.apply(data)
                self.device.receive(data)

    def _flush_output(self) -> bytes:
        with self._lock:
            data = self.to_host.apply(self.device.take_output())
            master = self._master
        if master is None or (self._watching and not self._client):
            # No port, or nobody has it open: the bytes go nowhere (a USB-serial chip drops
            # them; a pty would keep them for the next client, which a reset makes stale).
            self._tx_pending.clear()
            self._to_host_line.clear()
            return data
        if self.realtime:  # what the wire has carried by now
            line = self._to_host_line
            lost = line.lost
            line.put(data, self._sim_now_us())
            self.tx_overflow += line.lost - lost  # faster than the line: the UART's loss
            out = line.take(self._sim_now_us())
        else:
            out = bytes(self._tx_pending) + data
        if not out:
            return data
        try:
            written = os.write(master, out)
        except OSError:  # BlockingIOError: the pty's buffer is full
            written = 0
        del self._tx_pending[:]
        if self.realtime:
            self.tx_overflow += len(out) - written  # a real USB-serial device loses them too
        else:
            # Virtual time runs ahead of the reader (advance(20) makes 20 s of output at once):
            # kept for the next advance, as a real line would have spread it over those 20 s.
            self._tx_pending += out[written:]
        return data

    def _sim_now_us(self) -> int:
        return round((time.monotonic() - self._t0) * 1e6)

    def _serve(self) -> None:
        while not self._stop.is_set():
            self._run_calls()
            # Before the client's first bytes reach the device: they go to the booted one.
            self._watch_client()
            self._advance_to_now()
            with self._lock:
                timeout = idle_timeout(self.device)
            self._flush_output()
            now = self._sim_now_us()
            for due in (self._to_host_line.next_due_us(), self._to_device_line.next_due_us()):
                if due is not None:
                    timeout = min(timeout, max(0.0, (due - now) / 1e6))
            # A master with no client polls readable (HUP) for ever: not waited on, looked at
            # by `_watch_client` each pass (at most pty_support._MAX_IDLE apart). Nor while the
            # line holds the host's bytes: they wait in the pty, as in a UART's driver.
            listen = (self._master is not None and (self._client or not self._watching)
                      and len(self._to_device_line) < _RX_HELD)
            fds = [self._wake_r] + ([self._master] if listen and self._master is not None else [])
            try:
                readable, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                continue
            if self._wake_r in readable:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 1024)
            if self._master is not None and self._master in readable:
                self._pump_input(chunks=1)

    def _advance_to_now(self) -> None:
        """The device to the clock: what the host sent reaches it when its last bit is
        through; a jump of the clock (a suspend, SIGSTOP) is skipped in chunks, the lock free
        between them (one advance over an hour held it ~45 s, and robotd's tick with it)."""
        now = self._sim_now_us()
        while now - self.device.sim_us > _GAP_US and not self._stop.is_set():
            with self._lock:
                self.device.skip_to_us(min(now, self.device.sim_us + _GAP_CHUNK_US))
        data = self._to_device_line.take(now)
        with self._lock:
            device = self.device
            if data:
                device.advance_to_us(max(device.sim_us,
                                         math.ceil(self._to_device_line.through_us())))
                device.receive(self.to_device.apply(data))
            device.advance_to_us(max(device.sim_us, now))
