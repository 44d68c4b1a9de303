"""The serial port on the event loop: opened by pyserial, read and written on its fd directly.

pyserial sets the port up (termios: 8N1, raw, the baud rate; an exclusive lock); this module
does the I/O. It reads once when the loop says the fd is readable, and writes at once: a frame
is ~10 bytes and the kernel's buffer takes it, so the writer callback (an epoll registration,
a loop pass, a deregistration per frame, as a generic transport does) is only used when a
write would block. A failed read or write, or the end of the device, loses the port.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable

import serial

READ_SIZE = 4096  # bytes per read: a batch frame is 56, 115200 baud gives 1152 per 100 ms


class SerialPort:
    """An open serial device. ``lost`` resolves (with the exception, or None at the device's
    end) when it fails; ``close()`` ends it without resolving ``lost``."""

    def __init__(self, port: str, baudrate: int, on_data: Callable[[bytes], None]) -> None:
        """Open `port` (pyserial's SerialException, OSError or ValueError if it cannot be)."""
        self._loop = asyncio.get_running_loop()
        self.serial = serial.Serial(port, baudrate=baudrate, exclusive=True, timeout=0)
        self._fd = self.serial.fd
        os.set_blocking(self._fd, False)
        self._on_data = on_data
        self._pending = bytearray()  # what a write could not pass to the kernel yet
        self._closing = False
        self.lost: asyncio.Future[Exception | None] = self._loop.create_future()
        self._loop.add_reader(self._fd, self._readable)

    def is_closing(self) -> bool:
        return self._closing

    def write(self, data: bytes) -> None:
        if self._closing:
            return
        if self._pending:  # keep the order: behind what is already waiting
            self._pending += data
            return
        try:
            written = os.write(self._fd, data)
        except (BlockingIOError, InterruptedError):
            written = 0
        except OSError as exc:
            self._lose(exc)
            return
        if written < len(data):
            self._pending += data[written:]
            self._loop.add_writer(self._fd, self._writable)

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self.serial.close()

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO: the device went away (a pty's other end, a USB unplug)
            self._lose(exc)
            return
        if not data:
            self._lose(None)
            return
        self._on_data(data)

    def _writable(self) -> None:
        try:
            written = os.write(self._fd, self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lose(exc)
            return
        del self._pending[:written]
        if not self._pending:
            self._loop.remove_writer(self._fd)

    def _lose(self, exc: Exception | None) -> None:
        self.close()
        if not self.lost.done():
            self.lost.set_result(exc)
