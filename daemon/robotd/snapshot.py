"""One tick's output as typed values, built once; every output adapter renders from it.

The control loop turns each tick's :class:`TickOutput` into one :class:`Snapshot` (the ``odom``
and ``wheels`` payloads are built here and nowhere else, and tests validate them against
:mod:`robotd.output_messages`), then hands it to each :class:`OutputAdapter`: the Zenoh bus, the
MCAP sink, and the optional bridges (Foxglove, ROS 2, web). An adapter only renders; it never
talks to the controller, the link or another adapter.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

from robotd.core.odometry import Pose
from robotd.core.tick_io import GoalStatus, TickInput, TickOutput, WheelOutput
from robotd.inbox import EstopState


class Snapshot(NamedTuple):
    stamp_ns: int
    """Unix ns of this tick."""
    tick: int
    tick_input: TickInput
    output: TickOutput
    motor_seq: int | None
    """Sequence number of the MotorCommand sent for this tick (None: link down, not sent)."""
    odom: dict[str, Any]
    """The ``odom`` payload (output_messages.Odom)."""
    wheels: dict[str, Any]
    """The ``wheels`` payload (output_messages.Wheels)."""
    estop: EstopState
    truth: Pose | None = None
    """The simulator's true pose (``--sim`` only)."""
    truth_payload: dict[str, Any] | None = None
    """The ``sim/truth`` payload (output_messages.SimTruth), when ``truth`` is there."""
    serial: tuple[dict[str, Any], ...] = ()
    """Every telemetry frame received since the previous tick, as logged (``/control/input``)."""


class OutputAdapter(Protocol):
    """What an output adapter implements. All calls come on the loop thread and must be cheap:
    an adapter with slow work hands it to its own thread or queue. A snapshot and its payload
    dicts are shared by every adapter and read later by other threads (the log renders its
    records in the writer thread): an adapter reads them and never changes them."""

    def on_tick(self, snap: Snapshot) -> None: ...

    def on_status(self, status: dict[str, Any]) -> None: ...

    def on_event(self, event: dict[str, Any]) -> None: ...


def build_snapshot(
    stamp_ns: int, tick: int, tick_input: TickInput, out: TickOutput, motor_seq: int | None,
    estop: EstopState, truth: Pose | None = None, serial: tuple[dict[str, Any], ...] = (),
) -> Snapshot:
    stamp = stamp_ns / 1e9
    odom, wheels = odom_payload(stamp, tick, out), wheels_payload(stamp, tick, out)
    true = None if truth is None else {"stamp": stamp, "x": truth.x, "y": truth.y,
                                       "theta": truth.theta}
    return Snapshot(stamp_ns, tick, tick_input, out, motor_seq, odom, wheels, estop, truth,
                    true, serial)


def odom_payload(stamp: float, tick: int, out: TickOutput) -> dict[str, Any]:
    """The ``odom`` payload (output_messages.Odom) of one tick; `stamp` in Unix seconds."""
    return {
        "stamp": stamp, "frame_id": "odom", "child_frame_id": "base_link",
        "x": out.x, "y": out.y, "theta": out.theta, "v": out.v, "w": out.w,
        "cmd_v": out.cmd_v, "cmd_w": out.cmd_w,
        "limited_v": out.limited_v, "limited_w": out.limited_w,
        "mode": out.mode, "tick": tick, "goal": goal_payload(out.goal),
    }


def wheels_payload(stamp: float, tick: int, out: TickOutput) -> dict[str, Any]:
    """The ``wheels`` payload (output_messages.Wheels) of one tick."""
    return {
        "stamp": stamp, "tick": tick,
        "left": wheel_payload(out.left), "right": wheel_payload(out.right),
        "tune": None if out.tune is None else out.tune._asdict(),
    }


def wheel_payload(w: WheelOutput) -> dict[str, Any]:
    return {"counts": w.counts, "target": w.target, "measured": w.measured, "p": w.p, "i": w.i,
            "d": w.d, "ff": w.ff, "pwm": w.pwm}


def goal_payload(g: GoalStatus | None) -> dict[str, Any] | None:
    if g is None:
        return None
    return {"x": g.x, "y": g.y, "theta": g.theta, "distance": g.distance,
            "heading_error": g.heading_error}
