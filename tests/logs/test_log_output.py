"""What LogOutput writes: /status on change (plus a heartbeat), each value once per tick."""

from __future__ import annotations

from typing import Any

from robotd.logs.records import rounded, status_key, tf_record
from robotd.outputs import STATUS_HEARTBEAT_S, LogOutput


class Recorder:
    def __init__(self) -> None:
        self.records: list[tuple[str, Any, int]] = []

    def log(self, topic: str, payload: Any, log_time_ns: int) -> None:
        self.records.append((topic, payload, log_time_ns))

    def log_many(self, records: list[tuple[str, Any, int]]) -> None:
        self.records += records


def status(stamp: float, **changes: Any) -> dict[str, Any]:
    return {"stamp": stamp, "uptime": stamp - 100.0, "mode": "idle",
            "loop": {"ticks": int(stamp * 10), "late": 0, "lateness": {"p50": stamp}},
            "log": {"state": "ok", "written": int(stamp * 50), "dropped": 0},
            "link": {"state": "up", "detail": {"frames": int(stamp * 50)}}, **changes}


def test_status_is_logged_on_change_and_as_a_heartbeat() -> None:
    sink = Recorder()
    out = LogOutput(sink)  # type: ignore[arg-type]
    for s in range(101, 111):  # ten seconds of nothing but clocks and counters
        out.on_status(status(float(s)))
    out.on_status(status(111.0, mode="velocity"))
    out.on_status(status(112.0, mode="velocity"))
    out.on_status(status(113.0, mode="velocity", loop={"ticks": 1130, "late": 1}))
    out.on_status(status(113.0 + STATUS_HEARTBEAT_S, mode="velocity",
                         loop={"ticks": 1730, "late": 1}))
    stamps = [p["stamp"] for t, p, _ in sink.records if t == "/status"]
    assert stamps == [101.0, 111.0, 113.0, 113.0 + STATUS_HEARTBEAT_S]


def test_a_new_log_file_or_state_is_a_change() -> None:
    a = status(1.0, log={"state": "ok", "file": "a.mcap.active", "written": 1})
    b = status(2.0, log={"state": "ok", "file": "b.mcap.active", "written": 9})
    assert status_key(a) != status_key(b)
    assert status_key(status(1.0)) == status_key(status(2.0))


def test_rounding_keeps_ints_strings_and_structure() -> None:
    value = {"a": 0.1234567891, "b": [1, 2.00000049, None, "x", True], "c": {"d": -3.5e-7}}
    assert rounded(value) == {"a": 0.123457, "b": [1, 2.0, None, "x", True], "c": {"d": -0.0}}
    tf = tf_record(1_500_000_000, 1.23456789, -2.0, 3.0)
    assert tf["translation"]["x"] == 1.234568
    assert all(len(repr(v).split(".")[-1]) <= 7 for v in tf["rotation"].values())
