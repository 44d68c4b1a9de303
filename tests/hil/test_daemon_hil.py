"""The real daemon drives the real firmware in simavr: `robotd --port <pty>` with cmd_vel on Zenoh.

The daemon runs on the wall clock (100 ms ticks), so the harness runs in real time here. Truth
comes from the harness trace (the motor model's wheel speeds), not from what the daemon says.
Zenoh: one loopback client session on a free port, no scouting.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hil_support import Harness, TraceRow

from tests.conftest import pick_free_port
from tests.daemon.helpers import client_config
from tests.daemon_harness import Robotd

pytestmark = pytest.mark.timeout(600)  # may be the test that builds the harness and firmware

RADIUS, TRACK = 0.033, 0.16  # the daemon's default geometry (robotd --print-config)
NAME = "hil"


def wheel_targets(v: float, w: float) -> tuple[float, float]:
    """The course's inverse kinematics: wheel rad/s for body (v, w)."""
    return (v - w * TRACK / 2) / RADIUS, (v + w * TRACK / 2) / RADIUS


class CmdVel:
    """Publishes cmd_vel at 10 Hz from a thread (the daemon's 0.5 s deadman needs it)."""

    def __init__(self, session: Any) -> None:
        self.pub = session.declare_publisher(f"robot/{NAME}/cmd_vel")
        self.value: tuple[float, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            if self.value is not None:
                v, w = self.value
                self.pub.put(json.dumps({"linear": v, "angular": w}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.pub.undeclare()


@pytest.fixture
def bus_endpoint() -> str:
    return f"tcp/127.0.0.1:{pick_free_port()}"


def _wait(pred, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _hold(h: Harness, seconds: float, settle: float) -> list[TraceRow]:
    """Trace rows of the last ``seconds - settle`` s of a ``seconds`` s wall window."""
    time.sleep(settle)
    start = len(h.trace())
    time.sleep(seconds - settle)
    return h.trace()[start:]


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs)


def test_robotd_holds_wheel_targets_and_the_watchdog_catches_its_death(
    start_harness, tmp_path: Path, bus_endpoint: str
) -> None:
    link = tmp_path / "robot-base"
    # Boot delay: an Uno sits ~1 s in its bootloader after the DTR reset, eating bytes.
    h = start_harness("--link", str(link), "--trace-period", "0.01", "--boot-delay", "1.0",
                      speed=1.0)
    assert link.resolve() == Path(h.pty).resolve()
    daemon = Robotd(tmp_path, name=NAME, port=str(link), listen=bus_endpoint)
    sess = None
    cmd = None
    try:
        _wait(lambda: h.reset_times(), 20, "robotd to open the port (DTR reset)")
        sess = _wait(lambda: _try_open(bus_endpoint), 20, "the daemon's Zenoh endpoint")
        wheels: list[dict[str, Any]] = []
        sub = sess.declare_subscriber(
            f"robot/{NAME}/wheels", lambda s: wheels.append(json.loads(s.payload.to_bytes()))
        )
        _wait(lambda: any(w["left"]["counts"] is not None for w in wheels), 20,
              "wheels from the daemon")
        cmd = CmdVel(sess)
        for v, w in [(0.2, 0.0), (0.2, 1.0), (-0.15, 0.0)]:
            cmd.value = (v, w)
            rows = _hold(h, 3.0, 1.5)
            target_left, target_right = wheel_targets(v, w)
            left = _mean([r.wheel_speed_left for r in rows])
            right = _mean([r.wheel_speed_right for r in rows])
            print(f"cmd_vel ({v}, {w}): target {target_left:.3f}/{target_right:.3f} rad/s, "
                  f"model {left:.3f}/{right:.3f}")
            assert left == pytest.approx(target_left, rel=0.03), (v, w, daemon.stderr()[-2000:])
            assert right == pytest.approx(target_right, rel=0.03), (v, w)
            said = wheels[-5:]
            assert _mean([s["left"]["target"] for s in said]) == pytest.approx(target_left,
                                                                                rel=0.01)
            assert _mean([s["right"]["measured"] for s in said]) == pytest.approx(
                target_right, rel=0.15)

        # The daemon dies mid-drive: the firmware's watchdog stops both motors by itself.
        cmd.value = (0.2, 0.0)
        time.sleep(1.0)
        daemon.stop(signal.SIGKILL)
        rows = _wait(lambda: _stopped(h), 10, "PWM 0 after the daemon died")
        final = rows[-1].rx_bytes
        last_rx = next(r.time_s for r in rows if r.rx_bytes == final)
        stopped = next(r for r in rows if r.time_s > last_rx and r.all_pwm_zero)
        print(f"watchdog: PWM 0 {stopped.time_s - last_rx:.3f} s after the last byte")
        assert stopped.time_s - last_rx <= 0.300 + 0.020 + 0.010

        # A restarted daemon resets the board (DTR), handshakes and drives again.
        daemon.close()
        daemon = Robotd(tmp_path, name=NAME, port=str(link), listen=bus_endpoint)
        _wait(lambda: len(h.reset_times()) >= 2, 20, "the restarted daemon's DTR reset")
        rows = _wait(lambda: [r for r in h.trace() if r.resets >= 2
                              and r.wheel_speed_left > 0.8 * wheel_targets(0.2, 0)[0]],
                     20, "driving again after the restart")
        assert rows
        sub.undeclare()
    finally:
        if cmd is not None:
            cmd.close()
        if sess is not None:
            sess.close()
        daemon.close()


def _try_open(endpoint: str) -> Any:
    try:
        return zenoh.open(client_config(endpoint))
    except Exception:
        return None


def _stopped(h: Harness) -> list[TraceRow] | None:
    rows = h.trace()
    if not rows or rows[-1].client or not rows[-1].all_pwm_zero:
        return None
    final = rows[-1].rx_bytes
    last_rx = next(r.time_s for r in rows if r.rx_bytes == final)
    return rows if rows[-1].time_s > last_rx + 0.5 else None
