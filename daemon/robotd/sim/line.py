"""The serial line's rate: bytes take their time on the wire (sans-I/O, device µs in).

A UART sends one byte per 10 bit times (8N1): 86.8 µs at 115200 baud, 11.52 bytes a ms. The
real-time ``SimBase`` puts what the device sends (and what the host sent) on a ``Line`` and
hands each byte on once its last bit is through, so a 68-byte TelemetryBatch reaches the host
5.9 ms after the device began it, as from the firmware (whose frames came 6-7 ms later than
the unpaced simulator's). The virtual clock does not pace: it stays exact and fast.
"""

from __future__ import annotations

from robotd.protocol import DELIMITER
from robotd.protocol.messages import BAUD

BITS_PER_BYTE = 10  # start bit, 8 data bits, stop bit


def wire_us(n_bytes: int, baud: int = BAUD) -> float:
    """Time `n_bytes` take on the wire at `baud`, µs."""
    return n_bytes * BITS_PER_BYTE * 1e6 / baud


class Line:
    """One direction of a serial line: bytes queue, the line frees at its rate.

    ``put(data, now)`` queues bytes the sender wrote at `now` (they start when the line is
    free); ``take(now)`` returns those whose last bit is through by `now`; ``next_due_us()``
    is when the next frame (up to its 0x00 delimiter, or the queue's end) is through. Bytes
    beyond ``capacity`` waiting are lost (a sender faster than the line: ``lost`` counts
    them; the host side of a pty is held back instead, see ``SimBase``).

    With ``whole_frames`` a frame is handed on when its last byte is through, not byte by
    byte: the host cannot decode it sooner, and a client that opens the pty and flushes its
    input (pyserial does) never gets the tail of a frame without its head, which the
    unpaced sim never gave either (a CRC error at every open under load).
    """

    def __init__(self, baud: int = BAUD, capacity: int = 4096, *,
                 whole_frames: bool = False) -> None:
        if not (isinstance(baud, int) and 300 <= baud <= 4_000_000):
            raise ValueError(f"baud must be an integer 300..4000000, got {baud!r}")
        self.baud = baud
        self.byte_us = wire_us(1, baud)
        self.capacity = capacity
        self.whole_frames = whole_frames
        self.lost = 0
        self._queue = bytearray()
        self._head_us = 0.0  # when the first queued byte started (or starts) on the wire
        self._free_us = 0.0  # when the line is done with everything taken so far

    def __len__(self) -> int:
        return len(self._queue)

    def put(self, data: bytes, now_us: float) -> None:
        if not data:
            return
        if not self._queue:
            self._head_us = max(self._free_us, now_us)
        room = self.capacity - len(self._queue)
        if len(data) > room:
            self.lost += len(data) - max(room, 0)
            data = data[:max(room, 0)]
        self._queue += data

    def take(self, now_us: float) -> bytes:
        """The bytes through by `now_us` (oldest first)."""
        if not self._queue:
            return b""
        n = min(len(self._queue), int((now_us - self._head_us) / self.byte_us + 1e-9))
        if self.whole_frames and n < len(self._queue):
            n = self._queue.rfind(DELIMITER, 0, n) + 1  # up to the last frame through
        if n <= 0:
            return b""
        out = bytes(self._queue[:n])
        del self._queue[:n]
        self._head_us += n * self.byte_us
        self._free_us = self._head_us
        return out

    def through_us(self) -> float:
        """When the bytes taken last were through (the last one's end), µs."""
        return self._free_us

    def next_due_us(self) -> float | None:
        """When the next whole frame queued (or all that is queued) is through, or None."""
        if not self._queue:
            return None
        end = self._queue.find(DELIMITER)
        n = len(self._queue) if end < 0 else end + 1
        return self._head_us + n * self.byte_us

    def clear(self) -> None:
        """Drop what is queued (a reboot, an unplug, nobody listening)."""
        self._queue.clear()
