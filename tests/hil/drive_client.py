"""A minimal host for the watchdog test: handshake (HelloRequest every 0.5 s until a Hello), then
MotorCommand(left, right) every 20 ms.

Usage: drive_client.py PTY LEFT RIGHT. Prints DRIVING once telemetry shows the command applied;
runs until killed (the test SIGKILLs it to play a host that dies mid-drive).
"""

from __future__ import annotations

import sys
import time

import serial

from robotd.protocol import (
    PROTOCOL_VERSION,
    Decoder,
    Hello,
    HelloRequest,
    MotorCommand,
    Telemetry,
    encode,
)


def main(port: str, left: int, right: int) -> None:
    link = serial.Serial(port, 115200, timeout=0.005)
    decoder = Decoder()
    seq = 0
    hello = announced = False
    next_send = next_ask = time.monotonic()
    while True:
        if not hello and time.monotonic() >= next_ask:
            # Asked until the device answers, as robotd does: the boot Hello of the reset this
            # open causes can come before the port reads (a loaded machine), and a client
            # that only waited for it hung for good.
            link.write(encode(HelloRequest(PROTOCOL_VERSION), seq))
            seq = (seq + 1) % 256
            next_ask = time.monotonic() + 0.5
        for frame in decoder.feed(_read(link)):
            if isinstance(frame.message, Hello) and not hello:
                hello = True
            elif (isinstance(frame.message, Telemetry) and not announced
                  and frame.message.pwm_left == left):
                announced = True
                print("DRIVING", flush=True)
        if hello and time.monotonic() >= next_send:
            link.write(encode(MotorCommand(left, right), seq))
            seq = (seq + 1) % 256
            next_send += 0.020


def _read(link: serial.Serial) -> bytes:
    try:
        return link.read(512)
    except serial.SerialException:
        # "readiness to read but returned no data": the pty reported a hang-up for a moment
        # (seen on a loaded machine right after the open that resets the chip); read again.
        time.sleep(0.005)
        return b""


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
