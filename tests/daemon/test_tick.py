"""One daemon tick with fake link and bus: what reaches the controller and the motors."""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotd.bus import BusStats, Inbound
from robotd.bus_frontend import ZenohFrontEnd
from robotd.config import load_settings
from robotd.contract import KEYS, model
from robotd.link import LinkCounters, LinkState
from robotd.output_messages import Event, Odom, SimTruth, Status, Wheels
from robotd.outputs import BusOutput
from robotd.protocol.firmware import FirmwareReport
from robotd.service import Daemon
from robotd.ticker import DeadlineTicker


class FakeLink:
    hello = None
    seen_hello = None
    last_pwm = None
    in_force = (20, 300)
    reason = "fake"
    last_error = None
    batching = False

    def __init__(self, up: bool = True) -> None:
        self.up = up
        self.sent: list[tuple[int, int]] = []
        self.state = LinkState.UP
        self.counters = LinkCounters()
        self.firmware_report = FirmwareReport()

    def latest_telemetry(self) -> None:
        return None

    def send_motor(self, left: int, right: int) -> int:
        self.sent.append((left, right))
        return len(self.sent)

    def zero_motors(self, why: str) -> int:
        return self.send_motor(0, 0)


class FakeBus:
    def __init__(self) -> None:
        self.published: list[tuple[str, dict[str, Any]]] = []
        self.replies: list[dict[str, Any]] = []
        self.stats = BusStats()
        self.twins: set[str] = set()

    def drain(self) -> None:
        """Nothing waits here: the tests hand samples to the front-end themselves."""

    def publish(self, key: str, payload: dict[str, Any]) -> None:
        # what the real bus does: JSON, no NaN
        self.published.append((key, json.loads(json.dumps(payload, allow_nan=False))))

    def reply(self, query: Any, payload: dict[str, Any], short: str = "config") -> None:
        self.replies.append(payload)

    def reply_err(self, query: Any, payload: dict[str, Any]) -> None:
        self.replies.append({"error": payload})


class NeverStarted:
    """The ticker's scheduler here: these tests call ``Daemon.tick`` themselves."""

    def time(self) -> float:
        return 0.0

    def call_at(self, when: float, callback: Any) -> Any:
        raise AssertionError("the ticker is not started in these tests")


def _daemon(log_dir: str | None = None, **flags: Any) -> tuple[Daemon, FakeLink, FakeBus]:
    """A daemon without I/O; its state files (the e-stop latch) in a directory of its own.
    `flags`: settings by dotted path with "__" for the dots (controller__goal__method=...)."""
    log_dir = log_dir or tempfile.mkdtemp(prefix="robotd-tick-")
    more = {tuple(k.split("__")): v for k, v in flags.items()}
    d = Daemon(load_settings(flags={("log", "enabled"): False, ("log", "dir"): log_dir, **more}),
               env={})
    link, bus = FakeLink(), FakeBus()
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.zenoh = ZenohFrontEnd(bus, d.commands, d.status)  # type: ignore[arg-type]
    d.outputs.append(BusOutput(bus))  # type: ignore[arg-type]

    d.ticker = DeadlineTicker(0.1, d.tick, NeverStarted())
    return d, link, bus


def _inbound(key: str, payload: bytes, query: Any = None) -> Inbound:
    return Inbound(key, payload, len(payload), 0.0, query)


def _modes(bus: FakeBus) -> list[str]:
    return [p["mode"] for k, p in bus.published if k == "odom"]


def _events(bus: FakeBus, kind: str) -> list[dict[str, Any]]:
    return [p for k, p in bus.published if k == "events" and p["kind"] == kind]


def test_stop_in_the_same_tick_wins_whatever_the_arrival_order() -> None:
    d, link, bus = _daemon()
    d.zenoh.on_inbound([_inbound("stop", b""), _inbound("cmd_vel", b'{"linear":0.3,"angular":0}')])
    d.tick(0.1)
    assert _modes(bus)[-1] == "stop"
    assert link.sent[-1] == (0, 0)


def test_a_cmd_vel_that_waited_for_the_tick_lives_from_its_arrival() -> None:
    # The bus holds cmd_vel samples until the tick: the deadman (0.5 s) counts from arrival.
    d, _, bus = _daemon()
    arrived = Inbound("cmd_vel", b'{"linear":0.3,"angular":0}', 26, 0.05, None)
    d.zenoh.on_inbound([arrived])  # handed over by the tick at 0.1
    timeouts = []
    for now in (0.1, 0.5, 0.6):
        d.tick(now)
        timeouts.append(len(_events(bus, "cmd_timeout")))
    assert timeouts == [0, 0, 1]  # 0.6 - 0.05 > 0.5: expired at the third tick
    later = Inbound("cmd_vel", b'{"linear":0.3,"angular":0}', 26, time.monotonic() + 60, None)
    d.zenoh.on_inbound([later])  # a stamp from the future is taken as now, never later
    assert d.inbox.take(0.7).commands[-1].t <= time.monotonic()


def test_a_flood_is_bounded_per_tick_and_stop_still_wins() -> None:
    d, link, bus = _daemon()
    raw = b'{"linear": 0.1, "angular": 0.0}'
    d.zenoh.on_inbound([*(_inbound("cmd_vel", raw) for _ in range(1000)), _inbound("stop", b"")])
    assert d.inbox.counters.dropped_flood == 1000 - 256
    d.tick(0.1)
    assert _modes(bus)[-1] == "stop"
    assert link.sent[-1] == (0, 0)
    assert d.status()["errors"]["commands_dropped"] == 1000 - 256


def test_link_down_sends_nothing() -> None:
    d, link, bus = _daemon()
    link.up = False
    d.commands.cmd_vel("zenoh", 0.3, 0.0)
    d.tick(0.1)
    assert link.sent == []
    assert _modes(bus)[-1] == "link_down"


def test_estop_from_the_bus_latches_discards_and_release_does_not_resume() -> None:
    d, _, bus = _daemon()
    front = d.zenoh
    front.on_inbound([_inbound("estop", b'{"reason": "test"}')])
    front.on_inbound([_inbound("cmd_vel", b'{"linear":0.3,"angular":0}')])
    d.tick(0.1)
    assert _modes(bus)[-1] == "stop"
    assert d.status()["estop"]["latched"] is True
    assert d.status()["estop"]["reason"] == "test"
    assert d.status()["errors"]["inbox"]["discarded_latched"] == 1
    rejected = _events(bus, "rejected")
    assert rejected and "e-stop latched" in rejected[-1]["text"]
    front.on_inbound([_inbound("release", b"")])
    d.tick(0.2)
    assert _modes(bus)[-1] == "stop"  # still: nothing from before the release resumes
    assert _events(bus, "release")
    assert d.status()["estop"]["latched"] is False


def test_an_estop_with_a_garbage_payload_still_latches() -> None:
    d, _, _ = _daemon()
    d.zenoh.on_inbound([_inbound("estop", b"\xff{not json")])
    assert d.inbox.estop_state.latched


def test_a_release_with_a_bad_payload_is_refused() -> None:
    d, _, bus = _daemon()
    d.commands.estop("web", "test")
    d.zenoh.on_inbound([_inbound("release", b'{"reason": 3}')])
    d.tick(0.1)
    assert d.inbox.estop_state.latched
    assert _events(bus, "rejected")[-1]["key"] == "release"


def test_a_config_change_is_answered_after_the_tick_applied_it() -> None:
    d, _, bus = _daemon()
    d.zenoh.on_inbound([_inbound("config", b'{"controller": {"pid_left": {"kp": 7.5}}}', "q")])
    assert bus.replies == []
    d.tick(0.1)
    assert bus.replies[-1]["revision"] == 1
    assert bus.replies[-1]["config"]["controller"]["pid_left"]["kp"] == 7.5
    assert d.controller.params.pid_left.kp == 7.5


def test_a_bad_config_change_is_refused_with_the_field_named() -> None:
    d, _, bus = _daemon()
    d.zenoh.on_inbound([_inbound("config", b'{"controller": {"pid_left": {"kp": "x"}}}', "q")])
    assert "controller.pid_left.kp" in bus.replies[-1]["error"]["error"]
    assert d.status()["errors"]["rejected"]["config"] == 1


@pytest.mark.parametrize("payload", [b"notjson", b"[1]", b"null",
                                     b'{"controller": {}, "x": 1}'])
def test_a_config_change_that_does_not_parse_is_counted_and_announced(payload: bytes) -> None:
    """Refused by the front-end's parser, it had been answered but neither counted nor
    announced (config_rejected), unlike a refusal of the port's."""
    d, _, bus = _daemon()
    d.zenoh.on_inbound([_inbound("config", payload, "q")])
    assert "error" in bus.replies[-1]
    assert d.status()["errors"]["rejected"]["config"] == 1
    assert len(_events(bus, "config_rejected")) == 1


def test_status_says_no_batches_while_the_link_is_down() -> None:
    """The session keeps the last connection's batching until the next one: a status of an
    unplugged robot said its telemetry came in batches."""
    d, link, _bus = _daemon()
    link.batching = True  # type: ignore[misc]
    assert d.status()["link"]["batches"] is True
    link.up = False
    assert d.status()["link"]["batches"] is False


def test_config_rejections_are_rate_limited_and_counted_per_source() -> None:
    """A flood of bad config gets had given one config_rejected event (and a WARNING line)
    each, and errors.rejected_by_source had left them out of rejected_total's sum."""
    d, _, bus = _daemon()
    for _ in range(30):
        d.zenoh.on_inbound([_inbound("config", b"notjson", "q")])
    errors = d.status()["errors"]
    assert len(_events(bus, "config_rejected")) == 10
    assert errors["events_suppressed"] == 20
    assert errors["rejected"]["config"] == 30
    assert errors["rejected_by_source"] == {"zenoh": 30} and errors["rejected_total"] == 30


def test_commands_dropped_at_the_tick_are_refusals_counted_and_rate_limited() -> None:
    """Each command the tick dropped for priority had been its own `rejected` event, with no
    key, no rate limit and absent from errors.rejected: 200 events in one tick."""
    d, _, bus = _daemon()
    t = time.monotonic()
    for i in range(200):
        assert d.commands.cmd_vel("ros2", 0.1, 0.0, at=t - 0.05 + i * 1e-5).accepted
    d.zenoh.on_inbound([Inbound("cmd_vel", b'{"linear":0.0,"angular":0}', 26, t - 0.06,
                                None)])
    d.tick(t)
    dropped = _events(bus, "rejected")
    assert len(dropped) == 10
    assert dropped[0]["key"] == "cmd_vel" and dropped[0]["data"] == {"source": "ros2"}
    assert dropped[0]["text"].startswith("cmd_vel rejected: dropped at the tick: zenoh has")
    errors = d.status()["errors"]
    assert errors["inbox"]["refused_priority"] == 200
    assert errors["rejected"]["cmd_vel"] == 200 and errors["rejected_by_source"]["ros2"] == 200


def test_a_cmd_timeout_changed_at_run_time_is_the_sources_deadman_too() -> None:
    """The controller took the new deadman, the inbox kept arbitrating sources with the
    start-up one: with 5 s, a lower source took over a web stream still driving at 0.7 s."""
    d, _, _bus = _daemon()
    d.zenoh.on_inbound([_inbound("config", b'{"controller": {"cmd_timeout": 5.0}}', "q")])
    d.tick(0.1)
    assert d.controller.params.cmd_timeout == 5.0
    assert d.inbox.params.default_timeout == 5.0


def test_a_longer_cmd_timeout_keeps_the_stream_that_is_driving_at_its_tick() -> None:
    """The inbox forgot the streams with the old deadman at the very tick that applied the new
    one (before the parameters reached it): a lower source then took over a stream the
    controller still drove."""
    d, _, _bus = _daemon()
    t = time.monotonic()
    assert d.commands.cmd_vel("web", 0.3, 0.0, at=t).accepted
    d.tick(t + 0.05)
    d.zenoh.on_inbound([_inbound("config", b'{"controller": {"cmd_timeout": 5.0}}', "q")])
    d.tick(t + 0.55)  # web's last command is 0.55 s old: expired under 0.5, alive under 5
    assert d.controller.state.velocity is not None  # the controller keeps it
    taken = d.commands.cmd_vel("ros2", -0.3, 0.0, at=t + 0.6)
    assert not taken.accepted and "web has control" in (taken.reason or "")


def test_a_cmd_vel_sent_just_after_a_bus_release_in_the_same_drain_is_taken() -> None:
    """The release was stamped when handled and the cmd_vel with its arrival: one sent 1 ms
    after the release was refused as sent while latched."""
    d, _, bus = _daemon()
    d.commands.estop("web", "test")
    d.tick(time.monotonic())
    t = time.monotonic()
    release = Inbound("release", b"", 0, t, None)
    cmd = Inbound("cmd_vel", b'{"linear":0.2,"angular":0.0}', 28, t + 0.001, None)
    while time.monotonic() < t + 0.003:  # the drain comes a little later
        pass
    d.zenoh.on_inbound([release, cmd])
    assert not d.inbox.estop_state.latched
    assert d.inbox.counters.discarded_latched == 0
    assert not [e for e in _events(bus, "rejected") if "latched" in e["text"]]


@pytest.mark.parametrize("error", [ValueError("a bug"), asyncio.CancelledError()])
def test_a_tick_that_raises_ends_the_control_loop_with_the_motors_zeroed(
        error: BaseException) -> None:
    """Whatever it raises: a CancelledError from a bug had gone to the loop's handler and
    left the daemon running without ticks."""
    d, link, _bus = _daemon()
    ticks: list[float] = []

    def failing(now: float) -> None:
        ticks.append(now)
        if len(ticks) == 3:
            raise error

    d._on_deadline = failing  # type: ignore[method-assign]
    with pytest.raises(Exception) as ended:
        asyncio.run(asyncio.wait_for(d._control_loop(), 10))
    assert isinstance(ended.value, ValueError | RuntimeError) and len(ticks) == 3
    assert link.sent[-1] == (0, 0)


def test_published_payloads_match_their_models() -> None:
    """The snapshot and status builders produce exactly what the contract's models say."""
    d, _, bus = _daemon()
    d.commands.goal("zenoh", 1.0, 0.5, None)
    d.tick(0.1)
    d.zenoh.on_inbound([_inbound("cmd_vel", b'{"linear": NaN}')])
    bus.publish("status", d.status())
    models = {"odom": Odom, "wheels": Wheels, "status": Status, "events": Event}
    assert {k for k, _ in bus.published} == set(models)
    for key, payload in bus.published:
        models[key].model_validate(payload)
    outputs = {k.name: model(k.model) for k in KEYS if k.direction == "out" and k.model}
    assert outputs.pop("sim/truth") is SimTruth  # published by robotd --sim only
    assert outputs == models


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    key=st.sampled_from(["cmd_vel", "goal", "tune", "tune/alive", "release", "estop"]),
    raw=st.binary(max_size=64)
    | st.dictionaries(st.text(max_size=8), st.floats() | st.text(max_size=4) | st.none())
    .map(lambda d: json.dumps(d).encode()),
)
def test_garbage_never_moves_the_motors(key: str, raw: bytes) -> None:
    d, link, bus = _daemon()
    d.zenoh.on_inbound([_inbound(key, raw)])
    d.tick(0.1)
    # Either it was refused (counted, announced) or it was a valid command; never a crash,
    # and with no telemetry (link not confirmed) the motors get 0 regardless.
    assert d.commands.rejected.get(key, 0) == len(_events(bus, "rejected"))
    assert link.sent == [(0, 0)]


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (b'{"controller": {"cmd_timeout": 1e308}}', "controller.cmd_timeout"),
        (b'{"controller": {"cmd_timeout": 0}}', "controller.cmd_timeout"),
        (b'{"controller": {"pid_left": {"kp": 1e308}}}', "controller.pid_left.kp"),
        (b'{"controller": {"max_wheel_speed": 1e300}}', "controller.max_wheel_speed"),
    ],
)
def test_unbounded_settings_from_the_bus_are_refused(payload: bytes, field: str) -> None:
    d, _, bus = _daemon()
    before = d.controller.params
    d.zenoh.on_inbound([_inbound("config", payload, "q")])
    d.tick(0.1)
    assert field in bus.replies[-1]["error"]["error"]
    assert d.controller.params == before


@pytest.mark.parametrize(
    "payload",
    [b'{"x": 1e308, "y": 0}', b'{"x": -1.7e308, "y": 1e308}', b'{"x": 1, "y": 0, "theta": 1e9}'],
)
def test_unreachable_goals_are_refused(payload: bytes) -> None:
    d, _, bus = _daemon()
    d.zenoh.on_inbound([_inbound("goal", payload)])
    d.tick(0.1)
    assert _modes(bus)[-1] != "goal"
    assert d.commands.rejected["goal"] == 1


def test_an_absurd_cmd_vel_is_refused() -> None:
    d, _, _ = _daemon()
    assert not d.commands.cmd_vel("web", 1e308, 0.0).accepted
    assert d.commands.rejected_by_source == {"web": 1}


def test_a_reason_no_output_can_carry_is_made_utf8_and_bounded() -> None:
    """JSON parsers let a lone surrogate through ("\\ud800" from a Foxglove service call): the
    ROS 2 bridge's encoding of the status raised on it and ended the daemon."""
    d, _, bus = _daemon()
    reason = json.loads('{"r": "bump \\ud800 ' + "x" * 500 + '"}')["r"]
    d.commands.estop("foxglove", reason)
    d.tick(time.monotonic())
    shown = d.inbox.estop_state.reason
    assert shown is not None and shown.startswith("bump ? x") and len(shown) == 200
    shown.encode("utf-8")  # strict: every output can carry it
    d.commands.release("foxglove", "\udfff")
    d.tick(time.monotonic())
    assert _events(bus, "release") and not d.inbox.estop_state.latched


def test_a_preempted_goal_names_who_preempted_it() -> None:
    """goal_aborted said "preempted by cmd_vel" from source controller: with four front-ends,
    and several pages or clients in each, nobody could tell who took the robot."""
    from robotd.protocol.actions import TelemetrySample
    from robotd.protocol.messages import Telemetry

    d, _, bus = _daemon()
    for k, now in enumerate((0.1, 0.2, 0.3)):
        d._on_telemetry(TelemetrySample(Telemetry(k * 100_000, 0, 0, 0, 0, 0, 0), k, now))
        if now == 0.2:
            assert d.commands.goal("web", 2.0, 0.0, None).accepted
        if now == 0.3:
            assert d.commands.cmd_vel("ros2", 0.0, 0.0).accepted  # a zero Twist
        d.tick(now)
    (aborted,) = _events(bus, "goal_aborted")
    assert aborted["text"] == "preempted by cmd_vel from ros2"
    assert aborted["data"] == {"source": "controller", "by": "ros2"}


def _ticks_with_telemetry(d: Daemon, times: tuple[float, ...], each: Any = None) -> None:
    """Ticks at `times`, each after a telemetry sample (the link up); `each(now)` before it."""
    from robotd.protocol.actions import TelemetrySample
    from robotd.protocol.messages import Telemetry

    for k, now in enumerate(times):
        d._on_telemetry(TelemetrySample(Telemetry(k * 100_000, 0, 0, 0, 0, 0, 0), k, now))
        if each is not None:
            each(now)
        d.tick(now)


def test_every_event_a_command_caused_names_its_sender() -> None:
    """goal_accepted, a stop, a goal stopped and tune_started named nobody (data.source
    "controller" only), and who preempted a goal was found by matching the event's text: a web
    goal then a ros2 goal in one tick had named web."""
    d, _, bus = _daemon()

    def send(now: float) -> None:
        if now == 0.2:
            assert d.commands.goal("web", 2.0, 0.0, None).accepted
            assert d.commands.goal("ros2", 1.0, 0.0, None).accepted
        if now == 0.3:
            d.commands.stop("foxglove")

    _ticks_with_telemetry(d, (0.1, 0.2, 0.3), send)
    by = [(e["kind"], e["data"].get("by")) for k, e in bus.published
          if k == "events" and e["data"].get("source") == "controller"]
    assert by == [("link_up", None),  # what the tick saw by itself names nobody
                  ("goal_accepted", "web"), ("goal_aborted", "ros2"), ("goal_accepted", "ros2"),
                  ("goal_aborted", "foxglove"), ("stop", "foxglove")]
    (preempted, stopped) = _events(bus, "goal_aborted")
    assert preempted["text"] == "preempted by a new goal from ros2"
    assert stopped["text"] == "stopped from foxglove"


def test_a_flood_of_goals_or_estop_pairs_is_a_few_events_a_tick() -> None:
    """256 goals in one tick, each accepted and each preempting the last, had been 511 events
    (28 ms of the tick, 17 of them finding each one's sender); e-stop and release pairs one
    each. A source's events of one kind are announced 10 a second, the rest counted."""
    d, _, bus = _daemon()

    def flood(now: float) -> None:
        if now == 0.2:
            for i in range(256):
                assert d.commands.goal("zenoh", 1.0 + i * 1e-3, 0.0, None).accepted
        if now == 0.3:
            for _ in range(300):
                d.commands.estop("web", "flood")
                d.commands.release("web", presses=d.inbox.estop_state.presses)

    _ticks_with_telemetry(d, (0.1, 0.2, 0.3), flood)
    said = [(e["kind"], e["data"].get("by") or e["data"].get("source"))
            for k, e in bus.published if k == "events"]
    assert said.count(("goal_accepted", "zenoh")) == said.count(("goal_aborted", "zenoh")) == 10
    assert said.count(("estop", "web")) == said.count(("release", "web")) == 10
    assert ("goal_aborted", "estop") in said  # the latch's own stop ended the last goal
    assert d.commands.limiter.suppressed == (256 - 10) + (255 - 10) + 2 * (300 - 10)
    assert d.status()["errors"]["events_suppressed"] == d.commands.limiter.suppressed


def test_a_goal_running_when_the_daemon_stops_is_aborted_first() -> None:
    """A daemon stopped during a goal said only `stopping`, and `robotctl goto --wait` showed a
    stale, moving-looking pose until its timeout (60 s by default), then "timed out"."""
    d, link, bus = _daemon()
    bus.close = lambda: None  # type: ignore[attr-defined]
    d._started = True

    def send(now: float) -> None:
        if now == 0.1:
            assert d.commands.goal("zenoh", 2.0, 0.0, None).accepted

    _ticks_with_telemetry(d, (0.1, 0.2), send)
    link.last_pwm = (0, 0)  # the link's own close zeroed the motors
    d._shutdown("asked to stop")
    said = [(e["kind"], e["text"]) for k, e in bus.published if k == "events"][-2:]
    assert said == [("goal_aborted", "robotd stopping (asked to stop)"),
                    ("stopping", "robotd stopping (asked to stop): motors zeroed")]


def test_systemds_status_line_says_what_keeps_the_robot_still() -> None:
    """`systemctl status` showed only `mode stop` for a latched e-stop, and nothing of a motion
    lock or of logging off."""
    from robotd.status import status_line

    d, _, _ = _daemon()
    d.tick(0.1)
    assert status_line(d.status()) == "mode link_down, link up, 0 ticks, 0 late, 0 missed"
    d.commands.estop("web", "bump")
    d.commands.motion_lock = "no wiring check has passed"
    status = d.status()
    status["log"] = {"state": "off", "error": "No space left on device"}
    assert status_line(status).endswith(
        ", E-STOP latched by web, motion locked: no wiring check passed, "
        "log off: No space left on device")


def test_a_link_down_is_a_warning_in_the_journal(caplog: pytest.LogCaptureFixture) -> None:
    """A port that never opened was logged at INFO: `journalctl -p warning` showed nothing."""
    import logging

    d, _, _ = _daemon()
    with caplog.at_level(logging.INFO, logger="robotd"):
        d._on_link_state(False, "cannot open /dev/robot-base: No such file or directory")
        d._on_link_state(True, "connected to /dev/robot-base")
    assert [(r.levelno, r.getMessage().split(":")[0]) for r in caplog.records] == [
        (logging.WARNING, "event link"), (logging.INFO, "event link")]


def test_a_goal_the_controller_refuses_is_a_refusal_of_its_key() -> None:
    """A heading goal under goal.method "course" is refused by the controller: its event had no
    key, and `robotctl goto` (which waits on its key's refusals) said "did not obey"."""
    d, _, bus = _daemon(controller__goal__method="course")

    def send(now: float) -> None:
        if now == 0.1:
            assert d.commands.goal("web", 0.3, 0.0, 1.57).accepted  # judged at the tick

    _ticks_with_telemetry(d, (0.1, 0.2), send)
    (refused,) = _events(bus, "rejected")
    assert refused["key"] == "goal" and refused["data"]["by"] == "web"
    assert 'goal.method "course"' in refused["text"] and refused["text"].endswith(" from web")
