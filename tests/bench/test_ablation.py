"""bench/ablation.py: the controller held and the telemetry dropped after their warm-up, and
the originals back when restored (the bench's ``shell`` figure relies on both)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # bench/ lives at the repo root

from bench import ablation
from robotd.core.controller import Controller
from robotd.core.tick_io import CmdVel, TickInput, TickOutput
from robotd.core.tick_io import Telemetry as Sample
from robotd.protocol import Frame, Hello, LinkSession, LinkState, Telemetry, encode

WARM = ablation.WARM_TICKS


@pytest.fixture
def installed() -> Iterator[None]:
    restore = ablation.install()
    try:
        yield
    finally:
        restore()


def _tick(ctl: Controller, k: int) -> TickOutput:
    """A 0.2 m/s stream, the wheels turning at 40 counts a tick."""
    now = 0.1 * k
    return ctl.tick(TickInput(now=now, telemetry=Sample(k * 100_000, 40 * k, 40 * k),
                              link_up=True, commands=(CmdVel(0.2, 0.0, now),)))


def test_the_controller_is_held_after_its_warm_up(installed: None) -> None:
    ctl = Controller()
    outs = [_tick(ctl, k) for k in range(WARM + 5)]
    assert outs[WARM - 1].pwm_left != 0  # driving when it was frozen
    for k, out in enumerate(outs[WARM:], start=WARM):
        assert out == outs[WARM - 1]._replace(now=0.1 * k, events=())


def test_restore_gives_the_real_controller_back() -> None:
    ablation.install()()
    ctl = Controller()
    outs = [_tick(ctl, k) for k in range(WARM + 5)]
    assert outs[-1].x > outs[WARM].x  # the pose still follows the samples


def _up_session() -> LinkSession:
    s = LinkSession("/dev/robot")
    s.connected(0.0)
    s.on_frame(Frame(1, Hello(1, 1, 2, 3, 0x000F, 20, 300)), 0.0)
    assert s.state is LinkState.UP
    return s


def test_telemetry_is_dropped_after_its_warm_up_and_the_link_stays_up(installed: None) -> None:
    s = _up_session()
    delivered = []
    for k in range(WARM + 40):  # 40 frames 20 ms apart: 0.8 s, past the loss timeout
        now = 0.02 * (k + 1)
        frame = encode(Telemetry(k * 20_000, k, k, 0, 0, 0, 0), (k + 2) % 256)
        delivered.append(len(s.receive(frame, now)))
        assert s.on_timer(now) == []  # no loss: the bytes still count as telemetry
    assert all(delivered[:WARM]) and not any(delivered[WARM:])
    assert s.state is LinkState.UP
