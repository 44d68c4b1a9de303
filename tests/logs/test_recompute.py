"""robotctl recompute: any file of a run verified from its own state record, and every way a
file can fail to verify (a difference, a tick gap, no state, records that do not parse)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import Writer

from robotctl.cli import main
from robotd.core.params import ControllerParams
from robotd.logs import STATE_TOPIC, records
from robotd.logs.recompute import first_difference, recompute_file

from .synthetic import controller_metadata, controller_run, write_run

Record = tuple[str, dict[str, Any], int]
TICKS = 120


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def rotated(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """120 ticks, a new file every 40 ticks (each begins with a state record)."""
    return write_run(tmp_path_factory.mktemp("run"), controller_run(TICKS, state_every=40),
                     controller_metadata())


def raw_file(path: Path, records: Iterable[tuple[str, bytes, int]]) -> Path:
    """An MCAP file holding exactly `records` (topic, raw data, log time), finished."""
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("robotd", {"name": "testbot"})
        sid = w.register_schema("x", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        seq: dict[str, int] = {}
        for topic, data, t in records:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", sid)
            seq[topic] = seq.get(topic, 0) + 1
            w.add_message(channels[topic], t, data, t, seq[topic])
        w.finish()
    return path


def edited(records: Iterable[Record], edit: Callable[[Record], Record | None]
           ) -> Iterator[tuple[str, bytes, int]]:
    for r in records:
        out = edit(r)
        if out is not None:
            yield out[0], json.dumps(out[1]).encode(), out[2]


def test_every_file_of_a_rotated_run_verifies_on_its_own(
    capsys: pytest.CaptureFixture[str], rotated: list[Path]
) -> None:
    assert len(rotated) == 3
    for path, first in zip(rotated, (1, 41, 81), strict=True):
        report = recompute_file(path)
        assert report.ok, report.to_dict()
        assert (report.first_tick, report.last_tick, report.ticks) == (first, first + 39, 40)
        assert report.compared == {"/control/output": 0, "/wheels": 40, "/odom": 40,
                                   "/serial/motor": 0}  # the PWM is /wheels' pwm
    rc, out, err = run(capsys, "recompute", str(rotated[2]), str(rotated[1]), "--json")
    assert rc == 0, out + err
    result = json.loads(out)
    assert result["ok"] is True
    assert [f["first_tick"] for f in result["files"]] == [81, 41]
    rc, out, _ = run(capsys, "recompute", *map(str, rotated))
    assert rc == 0 and out.count("every output reproduced exactly") == 3
    assert "(ticks 41..80)" in out


def test_a_difference_is_the_first_field_that_moved(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # Run with kp=6 but the state record claims kp=7: the first PID output differs (on the
    # bare setpoint, the PID's reference model off: it would delay the first difference).
    defaults = ControllerParams()
    logged_params = defaults.model_copy(update={
        "pid_left": defaults.pid_left.model_copy(update={"reference_tau": 0.0})})
    claimed = logged_params.model_copy(
        update={"pid_left": logged_params.pid_left.model_copy(update={"kp": 7.0})}
    ).model_dump(mode="json")

    def claim(r: Record) -> Record:
        return (r[0], {**r[1], "params": claimed}, r[2]) if r[0] == STATE_TOPIC else r

    path = raw_file(tmp_path / "gains.mcap", edited(controller_run(30, logged_params), claim))
    rc, out, _ = run(capsys, "recompute", str(path), "--json")
    assert rc == 1
    diff = json.loads(out)["files"][0]["first_difference"]
    assert (diff["tick"], diff["topic"], diff["field"]) == (2, "/wheels", "left.p")
    assert diff["logged"] != diff["recomputed"]
    rc, out, _ = run(capsys, "recompute", str(path))
    assert rc == 1 and "DIFFERS at tick 2" in out and "/wheels left.p" in out


def test_a_tampered_motor_command_is_found(tmp_path: Path) -> None:
    def tamper(r: Record) -> Record:
        if r[0] == "/serial/motor" and r[1]["seq"] == 42:
            return r[0], {**r[1], "right": r[1]["right"] + 1}, r[2]
        return r

    path = raw_file(tmp_path / "motor.mcap", edited(controller_run(60, legacy=True), tamper))
    report = recompute_file(path)
    assert report.difference is not None and report.error is None
    d = report.difference
    assert (d.tick, d.topic, d.field, d.logged) == (42, "/serial/motor", "right", d.recomputed + 1)


def test_a_tampered_pwm_is_found(tmp_path: Path) -> None:
    def tamper(r: Record) -> Record:
        if r[0] == "/wheels" and r[1]["tick"] == 42:
            return r[0], {**r[1], "right": {**r[1]["right"], "pwm": r[1]["right"]["pwm"] + 1}}, r[2]
        return r

    report = recompute_file(raw_file(tmp_path / "pwm.mcap", edited(controller_run(60), tamper)))
    d = report.difference
    assert d is not None and (d.tick, d.topic, d.field) == (42, "/wheels", "right.pwm")


def test_a_derived_value_off_by_its_precision_is_found(tmp_path: Path) -> None:
    def tamper(r: Record) -> Record:
        if r[0] == "/odom" and r[1]["tick"] == 30:
            return r[0], {**r[1], "x": round(r[1]["x"] + 1e-6, 6)}, r[2]
        return r

    report = recompute_file(raw_file(tmp_path / "odom.mcap", edited(controller_run(60), tamper)))
    d = report.difference
    assert d is not None and (d.tick, d.topic, d.field) == (30, "/odom", "x")


def test_derived_floats_are_logged_at_their_precision_inputs_exactly() -> None:
    run = list(controller_run(80))
    odom = [p for t, p, _ in run if t == "/odom"]
    assert all(f"{p[k]!r}"[::-1].find(".") <= 6 for p in odom for k in ("x", "y", "theta"))
    assert any(p["x"] != 0.0 for p in odom)
    frame = {"seq": 3, "received": 12.345678912345}
    logged = records.control_input(7, {"now": 5000.123456789123}, [frame], 12)
    assert logged == {"tick": 7, "now": 5000.123456789123, "serial": [frame],
                      "motor_seq": 12}  # exact


def test_an_older_file_with_control_output_still_verifies(tmp_path: Path) -> None:
    """Its events (a goal accepted at tick 70) name no command: the events of today do."""
    run = list(controller_run(80, legacy=True))
    events = [e for topic, payload, _ in run if topic == "/control/output"
              for e in payload["events"]]
    assert {"kind": "goal_accepted", "detail": "x=0.2 y=0.3 theta=None"} in events
    (path,) = write_run(tmp_path / "legacy", iter(run), controller_metadata())
    report = recompute_file(path)
    assert report.ok, report.to_dict()
    assert report.compared == {"/control/output": 80, "/wheels": 0, "/odom": 0,
                               "/serial/motor": 80}


def test_missing_ticks_fail(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    def drop_tick_8(r: Record) -> Record | None:  # all of tick 8's records are gone
        return None if r[2] == controller_tick_time(8) else r

    path = raw_file(tmp_path / "gap.mcap", edited(controller_run(20), drop_tick_8))
    rc, out, err = run(capsys, "recompute", str(path), "--json")
    assert rc == 1, out + err
    result = json.loads(out)["files"][0]
    assert result["ok"] is False and result["ticks"] == 7 and result["last_tick"] == 7
    assert "ticks missing: tick 9" in result["error"] and "follows tick 7" in result["error"]
    rc, out, err = run(capsys, "recompute", str(path))
    assert rc == 1 and "recomputed 7 ticks (ticks 1..7)" in out
    assert err.startswith(f"robotctl: {path}: ticks missing")


def test_a_gap_only_in_the_input_fails_too(tmp_path: Path) -> None:
    def drop_input(r: Record) -> Record | None:  # e.g. that record was dropped on overflow
        return None if r[0] == "/control/input" and r[1]["tick"] == 5 else r

    path = raw_file(tmp_path / "gap.mcap", edited(controller_run(20), drop_input))
    report = recompute_file(path)
    assert not report.ok and report.ticks == 4 and "ticks missing: tick 6" in str(report.error)


def controller_tick_time(k: int) -> int:
    from .synthetic import PERIOD_NS, T0_NS

    return T0_NS + k * PERIOD_NS


def test_a_file_without_a_state_record_fails(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    def no_state(r: Record) -> Record | None:
        return None if r[0] == STATE_TOPIC else r

    path = raw_file(tmp_path / "nostate.mcap", edited(controller_run(10), no_state))
    rc, out, err = run(capsys, "recompute", str(path))
    assert rc == 1 and "no /control/state record" in err and str(path) in err
    assert "Traceback" not in out + err
    empty = raw_file(tmp_path / "odom.mcap", [("/odom", b'{"x": 0}', controller_tick_time(1))])
    assert "no /control/state record" in str(recompute_file(empty).error)


def test_a_state_without_ticks_after_it_fails(tmp_path: Path) -> None:
    records = [r for r in controller_run(3) if r[0] == STATE_TOPIC]
    path = raw_file(tmp_path / "s.mcap", edited(records, lambda r: r))
    assert "no /control/input records after the state" in str(recompute_file(path).error)


BROKEN_RECORDS = {
    "input not JSON": ("/control/input", 4, b'{"tick": 4, "now": ', "not valid JSON"),
    "input not an object": ("/control/input", 4, b"[1, 2]", "not a JSON object but list"),
    "input without tick": ("/control/input", 4, b'{"now": 1.0}', "no tick number"),
    "input not a TickInput": ("/control/input", 4, b'{"tick": 4, "now": "soon"}',
                              "not a TickInput"),
    "wheels not JSON": ("/wheels", 4, b"\xff\xfe", "not valid JSON"),
    "state not JSON": (STATE_TOPIC, 1, b"{", "not valid JSON"),
    "state params invalid": (STATE_TOPIC, 1, b'{"tick": 1, "params": {"period": -1}, '
                             b'"state": {}}', "not a controller state"),
    "state without state": (STATE_TOPIC, 1, b'{"tick": 1, "params": {}}',
                            "not a controller state"),
    "state not an object": (STATE_TOPIC, 1, b'{"tick": 1, "params": {}, "state": [1]}',
                            "not a controller state"),
    "state without params": (STATE_TOPIC, 1, b'{"tick": 1, "state": {}}',
                             "not a controller state"),
    "state without tick": (STATE_TOPIC, 1, b'{"tick": true, "params": {}, "state": {}}',
                           "no tick number"),
}


@pytest.mark.parametrize("case", sorted(BROKEN_RECORDS))
def test_a_record_that_does_not_parse_fails_clearly(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, case: str
) -> None:
    topic, tick, data, reason = BROKEN_RECORDS[case]

    def records() -> Iterator[tuple[str, bytes, int]]:
        for r in controller_run(10):
            at = r[2] in (controller_tick_time(tick), controller_tick_time(tick) - 1000)
            yield r[0], data if r[0] == topic and at else json.dumps(r[1]).encode(), r[2]

    path = raw_file(tmp_path / "broken.mcap", records())
    rc, out, err = run(capsys, "recompute", str(path))
    assert rc == 1, out
    assert reason in err and str(path) in err and topic in err
    assert "Traceback" not in out + err


@pytest.mark.parametrize(("field", "value"), [
    ("commands", [5]), ("commands", "ab"), ("now", 10**400), ("telemetry", [1, 2]),
], ids=["commands-of-ints", "commands-a-string", "now-401-digits", "telemetry-a-list"])
def test_a_tick_input_of_the_wrong_shape_fails_clearly(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, field: str, value: Any
) -> None:
    """Well-formed JSON, hostile values: an AttributeError or OverflowError came out as a
    traceback."""
    def edit(r: Record) -> Record:
        if r[0] == "/control/input" and r[1]["tick"] == 4:
            return r[0], {**r[1], field: value}, r[2]
        return r

    path = raw_file(tmp_path / "shape.mcap", edited(controller_run(10), edit))
    rc, out, err = run(capsys, "recompute", str(path))
    assert rc == 1, out
    assert "not a TickInput" in err and "(sequence 4)" in err
    assert "Traceback" not in out + err


def test_a_file_with_nothing_to_compare_is_no_verification(tmp_path: Path) -> None:
    """Inputs and state but no /odom or /wheels: it had said "every output reproduced
    exactly", having compared nothing."""
    records = [r for r in controller_run(10) if r[0] in (STATE_TOPIC, "/control/input")]
    path = raw_file(tmp_path / "inputs.mcap", edited(records, lambda r: r))
    report = recompute_file(path)
    assert report.ticks == 10 and not report.ok
    assert "no logged output (/wheels, /odom, /serial/motor) to compare" in str(report.error)


def test_one_bad_file_fails_the_command_and_the_others_are_reported(
    capsys: pytest.CaptureFixture[str], rotated: list[Path], tmp_path: Path
) -> None:
    cut = tmp_path / "cut.mcap"
    data = rotated[1].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    rc, out, err = run(capsys, "recompute", str(rotated[0]), str(cut), "--json")
    assert rc == 1 and "Traceback" not in out + err
    files = json.loads(out)["files"]
    assert files[0]["ok"] is True
    assert files[1]["ok"] is False and "truncated or unfinished" in files[1]["error"]
    assert "robotctl recover" in files[1]["error"]


@pytest.mark.parametrize(("logged", "recomputed", "found"), [
    ({"a": 1, "b": [1, 2]}, {"a": 1, "b": [1, 2]}, None),
    ({"a": 1.0}, {"a": 1}, None),  # same number
    ({"a": True}, {"a": 1}, ("a", True, 1)),  # a bool is not a number
    ({"a": 0.1 + 0.2}, {"a": 0.3}, ("a", 0.1 + 0.2, 0.3)),  # exact, not approximate
    ({"w": {"pwm": 3}}, {"w": {"pwm": 4}}, ("w.pwm", 3, 4)),
    ({"e": [1]}, {"e": [1, 2]}, ("e.length", 1, 2)),
    ({"a": 1}, {"a": 1, "z": 0}, ("z", "<absent>", 0)),
    ({"g": None}, {"g": {"x": 1}}, ("g", None, {"x": 1})),
])
def test_first_difference(logged: Any, recomputed: Any, found: Any) -> None:
    assert first_difference(logged, recomputed) == found


def test_a_wall_clock_stepped_back_mid_file_still_verifies(tmp_path: Path) -> None:
    """The daemon stamps records with the wall clock but writes them in program order: after
    an NTP step back of 2 s (a Pi without a real-time clock), a complete file had failed with
    `ticks missing ... records dropped`."""
    stepped = {"after": False}

    def step_back(r: Record) -> Record:
        topic, payload, t = r
        if topic == "/control/input" and payload["tick"] == 31:
            stepped["after"] = True
        if not stepped["after"]:
            return r
        t -= 2_000_000_000
        if "stamp" in payload:  # the tick's payloads carry its log time
            payload = {**payload, "stamp": t / 1e9}
        return topic, payload, t

    path = raw_file(tmp_path / "stepped.mcap", edited(controller_run(60), step_back))
    report = recompute_file(path)
    assert report.error is None and report.difference is None
    assert report.ticks == 60
