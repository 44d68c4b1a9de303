"""``python bench/ablation.py ROBOTD-ARGS``: robotd with its control logic taken out.

The bench's ``shell`` group runs this in place of ``robotd`` to measure what the shell costs on
its own: the same process, wake-ups, bus, log and motor frames, with the two largest parts of
the daemon's own logic made free once the link is up and the robot moving:

- the controller: after :data:`WARM_TICKS` ticks, ``Controller.tick`` returns its last output
  again (the PWMs held, no events), at the new tick's time;
- the telemetry decode: after :data:`WARM_TICKS` receives on an up link,
  ``LinkSession.receive`` keeps the link alive and drops the bytes (no frame decoded, no sample
  delivered, so no odometry and no telemetry in ``/control/input`` either).

So ``cpu_per_tick`` of this process against the skeleton's floor says how much of the ratio is
the shell's and how much the controller's and the decode's. Nothing here is part of robotd:
the patches are installed in this process only, before the daemon starts.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

WARM_TICKS = 30
"""Ticks (and receives) run for real first: the handshake, the first telemetry, a PWM held."""


def install() -> Callable[[], None]:
    """Patch the controller and the link session of this process (see the module docstring);
    returns what puts the originals back."""
    from robotd.core.controller import Controller
    from robotd.protocol.session import LinkSession, LinkState

    real_tick = Controller.tick
    real_receive = LinkSession.receive
    ticks: dict[int, int] = {}
    held: dict[int, Any] = {}

    def frozen_tick(self: Controller, inp: Any) -> Any:
        n = ticks[id(self)] = ticks.get(id(self), 0) + 1
        if n > WARM_TICKS and id(self) in held:
            return held[id(self)]._replace(now=inp.now)
        out = real_tick(self, inp)
        held[id(self)] = out._replace(events=())
        return out

    receives: dict[int, int] = {}

    def dropping_receive(self: LinkSession, data: bytes, now: float) -> list[Any]:
        if self.state is LinkState.UP:
            n = receives[id(self)] = receives.get(id(self), 0) + 1
            if n > WARM_TICKS:
                self._last_rx = now  # the link stays up: telemetry is still arriving
                return []
        return real_receive(self, data, now)

    def restore() -> None:
        Controller.tick = real_tick  # type: ignore[method-assign]
        LinkSession.receive = real_receive  # type: ignore[method-assign]

    Controller.tick = frozen_tick  # type: ignore[method-assign]
    LinkSession.receive = dropping_receive  # type: ignore[method-assign]
    return restore


def main() -> int:
    install()
    from robotd.launch import main as robotd_main

    return robotd_main()


if __name__ == "__main__":
    sys.argv[0] = "robotd"
    sys.exit(main())
