"""What one tick writes to the log, rendered from its values (pure: values in, records out).

The daemon's :class:`robotd.outputs.LogOutput` and ``robotctl recompute`` both render through
these functions, so a recomputed tick can be compared with the logged one exactly.

Inputs are written exactly (``/control/input``, ``/serial/motor``, the commands): they are
what re-runs the controller bit for bit. Derived floats (``/odom``, ``/wheels``, ``/tf``) are
rounded to :data:`DERIVED_DIGITS` decimals: 1 µm, 1 µrad, 1 µm/s, 1 µrad/s; wheel speeds to
1e-4 rad/s and the PID's terms to 1e-3 PWM; the quaternion of ``/tf`` to
:data:`QUATERNION_DIGITS` (about 0.2 µrad). Beyond that the digits are
noise that zstd cannot compress (a full double costs ~8 bytes, a rounded one 2-4).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from robotd.foxglove import frame_transform

DERIVED_DIGITS = 6
QUATERNION_DIGITS = 7
SPEED_DIGITS = 4  # wheel rad/s: one encoder count per 100 ms is ~0.17 rad/s
PWM_DIGITS = 3  # the PID's terms, in PWM units (the PWM sent is an integer)


def rounded(value: Any, digits: int = DERIVED_DIGITS) -> Any:
    """`value` with every float rounded to `digits` decimals (dicts and lists walked; ints,
    bools, strings, None as they are). Non-finite floats stay as they are."""
    kind = type(value)
    if kind is float:
        return round(value, digits)
    # floats rounded in place, not through a call each: a tick's records hold ~40 of them
    if kind is dict:
        return {k: round(v, digits) if type(v) is float else rounded(v, digits)
                for k, v in value.items()}
    if kind is list or kind is tuple:
        return [round(v, digits) if type(v) is float else rounded(v, digits) for v in value]
    return value


def control_input(tick: int, tick_input: Mapping[str, Any],
                  serial: Sequence[Mapping[str, Any]], motor_seq: int | None = None
                  ) -> dict[str, Any]:
    """``/control/input``: the tick number, ``TickInput.to_dict()``, every telemetry frame
    received since the previous tick (``serial``, in arrival order) and the frame seq of the
    MotorCommand the tick sent (``motor_seq``, None: link down, nothing sent; its PWM is
    ``/wheels`` ``left.pwm``/``right.pwm``), all exact: the tick's serial traffic in one record."""
    return {"tick": tick, **tick_input, "serial": list(serial), "motor_seq": motor_seq}


def odom_record(odom: Mapping[str, Any]) -> dict[str, Any]:
    """``/odom`` as logged: the bus payload with its derived floats rounded. ``stamp`` is the
    tick's log time in seconds and stays exact."""
    record: dict[str, Any] = rounded(odom if type(odom) is dict else dict(odom))
    record["stamp"] = odom["stamp"]
    return record


_WHEEL_DIGITS = {"target": SPEED_DIGITS, "measured": SPEED_DIGITS, "p": PWM_DIGITS,
                 "i": PWM_DIGITS, "d": PWM_DIGITS, "ff": PWM_DIGITS}


def wheels_record(wheels: Mapping[str, Any]) -> dict[str, Any]:
    """``/wheels`` as logged: the bus payload with its derived floats rounded; per wheel the
    speeds to :data:`SPEED_DIGITS` and the PID's terms to :data:`PWM_DIGITS`."""
    record: dict[str, Any] = {}
    for key, value in wheels.items():
        if key == "stamp":
            record[key] = value
        elif key == "left" or key == "right":
            record[key] = {k: round(v, _WHEEL_DIGITS.get(k, DERIVED_DIGITS))
                           if type(v) is float else rounded(v) for k, v in value.items()}
        else:
            record[key] = rounded(value)
    return record


def tf_record(stamp_ns: int, x: float, y: float, theta: float) -> dict[str, Any]:
    """``/tf`` (odom -> base_link) of the rounded pose."""
    tf = frame_transform(stamp_ns, round(x, DERIVED_DIGITS), round(y, DERIVED_DIGITS),
                         round(theta, DERIVED_DIGITS))
    tf["rotation"] = rounded(tf["rotation"], QUATERNION_DIGITS)
    return tf


STATUS_VOLATILE: dict[str, tuple[str, ...]] = {
    "": ("stamp", "uptime"),
    "loop": ("ticks", "lateness", "work"),
    "link": ("detail",),
    "log": ("written", "bytes", "flushes", "flushed", "queued", "files", "deleted",
            "deleted_bytes", "total_bytes", "free_bytes"),
}
"""Status fields that change every second while nothing happens (clocks, counters of normal
work): a change in them alone does not log a ``/status`` record (see :func:`status_key`)."""


def status_key(status: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a status payload whose change is worth a ``/status`` record."""
    key = {k: v for k, v in status.items() if k not in STATUS_VOLATILE[""]}
    for section, fields in STATUS_VOLATILE.items():
        part = key.get(section)
        if section and isinstance(part, dict):
            key[section] = {k: v for k, v in part.items() if k not in fields}
    return key
