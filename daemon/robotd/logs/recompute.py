"""Re-run the controller over one log file and compare, tick by tick, with what was logged.

Every file starts with a ``/control/state`` record: the tick number ``k`` of the file's first
tick, the controller parameters and ``Controller.export_state()`` just before tick ``k``. The
controller is restored from it (``Controller.restore``) and fed the file's ``/control/input``
records (``TickInput.from_dict``) one tick after the other; each tick's recomputed output,
rendered as the daemon renders it (:mod:`robotd.logs.records`: derived floats rounded to their
logged precision), must equal the logged ``/odom`` and ``/wheels`` exactly, and its PWM the one
of ``/serial/motor``. Files of older versions, which logged ``/control/output``
(``TickOutput.to_dict()``), are compared on it, every field exactly. So any file of a rotated
run can be verified on its own.

A tick's records are the ones logged with its input's log time (the daemon stamps them all with
the tick's time). The tick numbers of the inputs must run on without a gap from the state's:
a missing tick (dropped or cut records) ends the verification with an error, since the state
after it is unknown.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotd.logs import STATE_TOPIC, records
from robotd.logs.reader import LogError, LogFile, Message, iso, iter_messages, open_log

INPUT, OUTPUT, MOTOR = "/control/input", "/control/output", "/serial/motor"
ODOM, WHEELS = "/odom", "/wheels"
COMPARED = (OUTPUT, WHEELS, ODOM, MOTOR)
"""In this order: the first difference names the field (p, i, pwm...) that moved."""
LEGACY = (OUTPUT, MOTOR)
"""A tick logged with ``/control/output`` (older files, whose ``/odom`` and ``/wheels`` are at
full precision): compared on that."""
TOPICS = (STATE_TOPIC, INPUT, *COMPARED)


@dataclass(frozen=True)
class Difference:
    """The first value the recomputed controller does not reproduce."""

    tick: int
    log_time_ns: int
    topic: str
    field: str
    logged: Any
    recomputed: Any

    def to_dict(self) -> dict[str, Any]:
        return {
            "tick": self.tick, "log_time_ns": self.log_time_ns, "log_time": iso(self.log_time_ns),
            "topic": self.topic, "field": self.field, "logged": self.logged,
            "recomputed": self.recomputed,
        }

    def text(self) -> str:
        return (
            f"tick {self.tick} ({iso(self.log_time_ns)}): {self.topic} {self.field}: "
            f"logged {self.logged!r}, recomputed {self.recomputed!r}"
        )


@dataclass
class RecomputeReport:
    """What :func:`recompute_file` found. ``ok``: every tick verified and reproduced."""

    file: Path
    first_tick: int | None = None
    ticks: int = 0
    compared: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COMPARED, 0))
    difference: Difference | None = None
    error: str | None = None  # why the file could not be verified (to its end)

    @property
    def ok(self) -> bool:
        return self.error is None and self.difference is None

    @property
    def last_tick(self) -> int | None:
        return None if self.first_tick is None or not self.ticks else (
            self.first_tick + self.ticks - 1
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": str(self.file),
            "ok": self.ok,
            "match": self.difference is None,
            "first_tick": self.first_tick,
            "last_tick": self.last_tick,
            "ticks": self.ticks,
            "compared": self.compared,
            "first_difference": None if self.difference is None else self.difference.to_dict(),
            "error": self.error,
        }


def first_difference(logged: Any, recomputed: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first (path, logged, recomputed) where two JSON values differ, exactly."""
    if isinstance(logged, dict) and isinstance(recomputed, dict):
        for k in sorted(logged.keys() | recomputed.keys()):
            where = f"{path}.{k}" if path else k
            if k not in logged or k not in recomputed:
                return where, logged.get(k, "<absent>"), recomputed.get(k, "<absent>")
            found = first_difference(logged[k], recomputed[k], where)
            if found:
                return found
        return None
    if isinstance(logged, list) and isinstance(recomputed, list):
        for i, (a, b) in enumerate(zip(logged, recomputed, strict=False)):
            found = first_difference(a, b, f"{path}[{i}]")
            if found:
                return found
        if len(logged) != len(recomputed):
            return f"{path}.length", len(logged), len(recomputed)
        return None
    # exact: same type class (bool is not a number here) and same value, bit for bit
    if type(logged) is not type(recomputed) and not (
        isinstance(logged, int | float) and isinstance(recomputed, int | float)
        and not isinstance(logged, bool) and not isinstance(recomputed, bool)
    ):
        return path, logged, recomputed
    if logged != recomputed:
        return path, logged, recomputed
    return None


def _tick_number(m: Message, value: dict[str, Any]) -> int:
    tick = value.get("tick")
    if isinstance(tick, bool) or not isinstance(tick, int):
        raise LogError(f"{m.where()}: no tick number (\"tick\" is {tick!r})")
    return tick


def _restore(m: Message) -> tuple[Any, int]:
    """(Controller, first tick) from a /control/state record."""
    from robotd.core.controller import Controller
    from robotd.core.params import ControllerParams

    value = m.record()
    tick = _tick_number(m, value)
    state = value.get("state")
    if not isinstance(state, dict):
        raise LogError(f"{m.where()}: not a controller state: \"state\" is not a JSON object")
    try:
        params = ControllerParams.model_validate(value.get("params"))
        return Controller.restore(params, state), tick
    except _MALFORMED as exc:
        raise LogError(f"{m.where()}: not a controller state: {type(exc).__name__}: {exc}") \
            from None


_MALFORMED = (KeyError, TypeError, ValueError, AttributeError, ArithmeticError, RecursionError)
"""What reading a hostile record into the controller's values can raise (ValidationError is a
ValueError; a 401-digit integer an OverflowError; a list where a dict belongs an
AttributeError): each is the record's fault, named as such."""


def legacy_output(out: Any) -> dict[str, Any]:
    """``/control/output`` as older daemons logged it: ``TickOutput.to_dict()`` without what
    it gained since (the index of the command an event answers)."""
    plain: dict[str, Any] = out.to_dict()
    for event in plain["events"]:
        del event["command"]
    return plain


def _compare(topic: str, payload: dict[str, Any], out: Any, tick: int, log_time_ns: int) \
        -> tuple[str, Any, Any] | None:
    from robotd.snapshot import odom_payload, wheels_payload

    stamp = log_time_ns / 1e9  # the daemon stamps a tick's payloads with its log time
    if topic == OUTPUT:
        return first_difference(payload, legacy_output(out))
    if topic == ODOM:
        return first_difference(payload, records.odom_record(odom_payload(stamp, tick, out)))
    if topic == WHEELS:
        return first_difference(payload, records.wheels_record(wheels_payload(stamp, tick, out)))
    return first_difference(  # /serial/motor: the PWM that went to the MCU
        {"left": payload.get("left", "<absent>"), "right": payload.get("right", "<absent>")},
        {"left": out.pwm_left, "right": out.pwm_right},
    )


def recompute(log: LogFile) -> RecomputeReport:
    """Verify one open file (see the module doc); bad records end it with ``report.error``."""
    from robotd.core.controller import TickInput

    report = RecomputeReport(log.path)
    controller: Any = None
    expected = 0
    try:
        # In the order the daemon wrote them (its one queue), not by log time: the wall clock
        # that stamps them may step back (NTP on a robot without a real-time clock), and a
        # complete file then read as ticks missing. All records of a tick share its log time
        # and are written together; the state comes before the first tick.
        records = iter_messages(log, TOPICS)
        for log_time, group in itertools.groupby(records, key=lambda m: m.log_time):
            messages = list(group)
            for m in messages:
                if m.topic == STATE_TOPIC and controller is None:
                    controller, expected = _restore(m)
                    report.first_tick = expected
            inputs = [m for m in messages if m.topic == INPUT]
            if not inputs:
                continue
            if controller is None:
                report.error = (
                    f"{log.path}: no {STATE_TOPIC} record before the first tick "
                    f"({iso(log_time)}): the controller's state at the start of this file "
                    "is unknown, nothing can be recomputed"
                )
                return report
            for m in inputs:
                value = m.record()
                tick = _tick_number(m, value)
                if tick != expected:
                    report.error = (
                        f"{log.path}: ticks missing: tick {tick} at {iso(log_time)} follows "
                        f"tick {expected - 1} (records dropped or cut); verified up to there"
                        if tick > expected else
                        f"{m.where()}: tick {tick} out of order (expected {expected})"
                    )
                    return report
                try:
                    inp = TickInput.from_dict(value)
                except _MALFORMED as exc:
                    raise LogError(f"{m.where()}: not a TickInput: {type(exc).__name__}: {exc}") \
                        from None
                out = controller.tick(inp)
                report.ticks += 1
                expected += 1
                # Each topic's first message at this time belongs to the tick.
                legacy = any(o.topic == OUTPUT for o in messages)
                for topic in LEGACY if legacy else COMPARED[1:]:
                    logged = next((o for o in messages if o.topic == topic), None)
                    if logged is None:
                        continue
                    report.compared[topic] += 1
                    found = _compare(topic, logged.record(), out, tick, log_time)
                    if found:
                        report.difference = Difference(tick, log_time, topic, *found)
                        return report
    except LogError as exc:
        report.error = str(exc)
        return report
    if controller is None:
        report.error = (
            f"{log.path}: no {STATE_TOPIC} record: the controller's state at the start of "
            "this file is unknown, nothing can be recomputed"
        )
    elif report.ticks == 0:
        report.error = f"{log.path}: no {INPUT} records after the state: nothing to recompute"
    elif not any(report.compared.values()):
        report.error = (f"{log.path}: {report.ticks} ticks recomputed but no logged output "
                        f"({', '.join(COMPARED[1:])}) to compare them with: nothing verified")
    return report


def recompute_file(path: Path | str) -> RecomputeReport:
    """:func:`recompute` of the file at `path`; a file that cannot be opened is an error."""
    try:
        log = open_log(path)
    except LogError as exc:
        return RecomputeReport(Path(path), error=str(exc))
    return recompute(log)
