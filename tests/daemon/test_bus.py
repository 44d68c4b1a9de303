"""The Zenoh hand-off: callbacks only queue; one wake-up per burst; queries answered on the loop."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable

import zenoh

from robotd.bus import WAKE_BACKLOG, Bus, Inbound, zenoh_config
from robotd.link_sections import ZenohSettings
from robotd.messages import MAX_PAYLOAD_BYTES

from .helpers import client_config, free_port


def _settings() -> ZenohSettings:
    return ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",))


def test_default_config_is_loopback_peer_without_multicast() -> None:
    cfg = zenoh_config(ZenohSettings())
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("connect/endpoints")) == []
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False


def test_zenoh_config_file_is_the_base(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/127.0.0.1:1"]}, '
                    'scouting: {multicast: {enabled: false}}}')
    cfg = zenoh_config(ZenohSettings(config_file=str(path)))
    assert json.loads(cfg.get_json("mode")) == "client"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    cfg = zenoh_config(ZenohSettings(config_file=str(path), connect=("tcp/127.0.0.1:2",)))
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:2"]
    assert json.loads(cfg.get_json("mode")) == "client"  # not given here: the file's


def _until(pred: Callable[[], object], what: str | Callable[[], str],
           timeout: float = 20.0) -> None:
    """Block (the event loop too, on purpose) until ``pred()`` holds."""
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, \
            f"not within {timeout} s: {what if isinstance(what, str) else what()}"
        time.sleep(0.005)


def test_burst_is_one_wakeup_and_queries_are_answered_on_the_loop() -> None:
    settings = _settings()

    async def main() -> tuple[list[list[Inbound]], Bus, list[tuple[bool, bytes]]]:
        batches: list[list[Inbound]] = []
        drained = asyncio.Event()
        loop = asyncio.get_running_loop()
        bus: Bus

        def handler(items: list[Inbound]) -> None:
            batches.append(items)
            drained.set()
            for item in items:
                if item.query is not None:
                    bus.reply(item.query, {"size": item.size})

        bus = Bus(settings, "unit", loop, handler)
        bus.open()
        bus.declare()  # the master: subscribers, queryables, publishers
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            # BLOCK: a starved client (the stress pass) would otherwise drop some of the burst
            # in its own queue, and the 52 would never all arrive
            pubs = {k: client.declare_publisher(f"robot/unit/{k}",
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in ("cmd_vel", "stop", "goal")}
            querier = client.declare_querier("robot/unit/config", timeout=10.0)
            # The client sends only once it knows of the bus's subscribers and queryable.
            _until(lambda: all(p.matching_status.matching for p in pubs.values())
                   and querier.matching_status.matching, "the bus's declarations")
            # The loop is blocked for the whole burst (this is sync code): every sample
            # lands in the deque and exactly one wake-up is scheduled.
            for i in range(50):
                pubs["cmd_vel"].put(json.dumps({"i": i}))
            pubs["stop"].put(b"")
            pubs["goal"].put(b"x" * (MAX_PAYLOAD_BYTES + 1))
            # Still blocked: wait for all 52 to be queued (the hand-off's own deque).
            _until(lambda: len(bus._queue) == 52, "52 samples queued")
            assert batches == []
            await asyncio.wait_for(drained.wait(), 20)
            answers: list[tuple[bool, bytes]] = []

            def ask() -> None:
                for r in querier.get(payload=b'{"a": 1}'):
                    answers.append((r.ok is not None, (r.ok or r.err).payload.to_bytes()))

            await asyncio.to_thread(ask)
            return batches, bus, answers
        finally:
            client.close()
            bus.close()

    batches, bus, answers = asyncio.run(main())
    first = batches[0]
    assert len(first) == 52  # the whole burst in one batch
    # In order per key (samples of different keys are not ordered with respect to each other).
    assert [json.loads(it.payload)["i"] for it in first if it.key == "cmd_vel"] == list(range(50))
    assert sorted(it.key for it in first if it.key != "cmd_vel") == ["goal", "stop"]
    oversized = next(it for it in first if it.key == "goal")
    assert oversized.payload is None and oversized.size == MAX_PAYLOAD_BYTES + 1
    assert bus.stats.wakeups == 2  # the burst, then the query
    assert answers == [(True, b'{"size": 8}')]


def test_cmd_vel_waits_for_the_tick_and_every_other_input_wakes_the_loop() -> None:
    settings = _settings()

    async def main() -> tuple[list[list[str]], int, int]:
        batches: list[list[str]] = []
        bus = Bus(settings, "unit3", asyncio.get_running_loop(),
                  lambda items: batches.append([it.key for it in items]))
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            keys = ("cmd_vel", "goal", "tune", "release", "stop", "estop")
            pubs = {k: client.declare_publisher(f"robot/unit3/{k}",  # BLOCK: as above
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in keys}
            _until(lambda: all(p.matching_status.matching for p in pubs.values()),
                   "the bus's subscribers")
            for i in range(3):
                pubs["cmd_vel"].put(json.dumps({"i": i}))
            _until(lambda: len(bus._queue) == 3, "3 samples queued")
            for _ in range(3):  # a wake-up scheduled by a callback would run here
                await asyncio.sleep(0)
            woken_before_tick = bus.stats.wakeups
            bus.drain()  # what the tick does first
            for k in keys[1:]:  # each on its own wakes the loop
                pubs[k].put(b"{}")
                await asyncio.wait_for(_wait_for(lambda k=k: batches[-1] == [k]), 20)
            for i in range(WAKE_BACKLOG + 1):  # a flood is parsed as it comes, not by the tick
                pubs["cmd_vel"].put(json.dumps({"i": i}))

            def flood_handled() -> bool:
                return sum(map(len, batches)) >= 3 + 5 + WAKE_BACKLOG

            await asyncio.wait_for(_wait_for(flood_handled), 20)
            return batches, woken_before_tick, bus.stats.wakeups
        finally:
            client.close()
            bus.close()

    batches, woken_before_tick, woken = asyncio.run(main())
    assert woken_before_tick == 0
    assert batches[:6] == [["cmd_vel"] * 3, ["goal"], ["tune"], ["release"], ["stop"],
                           ["estop"]]
    assert woken >= 6  # five inputs, then the backlog (once or more: the loop drains as it can)


async def _wait_for(pred: Callable[[], object]) -> None:
    while not pred():
        await asyncio.sleep(0.005)


def test_publish_never_raises_after_close() -> None:
    async def main() -> None:
        settings = _settings()
        bus = Bus(settings, "unit2", asyncio.get_running_loop(), lambda items: None)
        bus.open()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            bus.declare()  # the master: subscribers, queryables, publishers
            # Nobody subscribes yet (the bus's own subscriber of its inputs is no match):
            # the payload is not even encoded (no error for the NaN).
            bus.publish("odom", {"x": float("nan")})
            assert bus.stats.publish_errors == 0
            got: list[bytes] = []
            sub = client.declare_subscriber(bus.key("odom"), lambda s: got.append(
                s.payload.to_bytes()))
            # Zenoh's matching listener tells the bus, on its own thread.
            _until(lambda: bus._watched["odom"], "the bus to see its odom subscriber")
            assert not bus._watched["wheels"]
            bus.publish("odom", {"x": 1.0})
            bus.publish("odom", {"x": float("nan")})  # not JSON: counted, not raised
            assert bus.stats.publish_errors == 1
            _until(lambda: got, "the odom sample")
            assert [json.loads(g) for g in got] == [{"x": 1.0}]
            sub.undeclare()
            _until(lambda: not bus._watched["odom"], "the bus to see its subscriber go")
            bus.publish("odom", {"x": float("nan")})  # unwatched again: not encoded
            assert bus.stats.publish_errors == 1
        finally:  # a failed assertion must not leave the session (and its threads) open
            client.close()
            bus.close()
        bus.close()  # idempotent
        bus.publish("odom", {"x": 1.0})

    asyncio.run(main())


def test_a_twin_seen_during_the_election_is_announced_once_master() -> None:
    """A token that arrived between open() and declare() was recorded but never announced:
    two daemons that met within the election's window both ran as master, with no `twin`."""
    settings = _settings()
    twin = "f" * 32

    async def main() -> tuple[list[tuple[str, bool]], set[str]]:
        seen: list[tuple[str, bool]] = []
        bus = Bus(settings, "tw", asyncio.get_running_loop(), lambda items: None,
                  on_twin=lambda zid, appeared: seen.append((zid, appeared)))
        bus.open()
        other = zenoh.open(client_config(settings.listen[0]))
        try:
            token = other.liveliness().declare_token(f"robot/tw/instance/{twin}")
            await asyncio.wait_for(_wait_for(lambda: twin in bus.instances()), 20)
            assert seen == []  # not master yet: only recorded
            bus.declare()
            await asyncio.wait_for(_wait_for(lambda: seen), 20)
            twins = set(bus.twins)
            token.undeclare()
            await asyncio.wait_for(_wait_for(lambda: len(seen) == 2), 20)
            return seen, twins
        finally:
            other.close()
            bus.close()

    seen, twins = asyncio.run(main())
    assert twins == {twin}
    assert seen == [(twin, True), (twin, False)]


def test_queries_beyond_the_limit_are_answered_busy_on_zenohs_thread() -> None:
    """Every query waited for the loop: 3000 config queries held it 4.3 s without a tick."""
    from robotd.bus import QUERIES_WAITING_LIMIT

    settings = _settings()
    extra = 5

    async def main() -> list[bytes]:
        drained = asyncio.Event()
        bus: Bus

        def handler(items: list[Inbound]) -> None:
            for item in items:
                if item.query is not None:
                    bus.reply(item.query, {"ok": True})
            drained.set()

        bus = Bus(settings, "unit", asyncio.get_running_loop(), handler)
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            querier = client.declare_querier("robot/unit/config", timeout=10.0)
            _until(lambda: querier.matching_status.matching, "the bus's queryable")
            replies: list[bytes] = []
            # The loop is blocked (sync code): the queries pile up on Zenoh's side.
            handlers = [querier.get() for _ in range(QUERIES_WAITING_LIMIT + extra)]
            _until(lambda: bus.stats.queries_refused_busy == extra, "the extra ones refused")
            await asyncio.wait_for(drained.wait(), 20)
            for h in handlers:
                replies.extend(r.ok.payload.to_bytes() if r.ok is not None
                               else b"ERR " + r.err.payload.to_bytes() for r in h)
            return replies
        finally:
            client.close()
            bus.close()

    replies = asyncio.run(main())
    busy = [r for r in replies if r.startswith(b"ERR") and b"daemon busy" in r]
    assert len(busy) == extra and replies.count(b'{"ok": true}') == QUERIES_WAITING_LIMIT


def test_an_event_answering_a_new_subscribers_first_command_reaches_it() -> None:
    """robotctl subscribes to ``events`` and sends its command at once. Zenoh's matching
    listener tells the bus of that subscriber after the command may already have arrived, so an
    event put only while the listener had spoken was lost: ``goto`` on a latched robot saw no
    refusal and said "the daemon did not obey"."""
    settings = _settings()
    rounds = 40

    async def main() -> tuple[int, int]:
        bus: Bus

        def handler(items: list[Inbound]) -> None:
            for item in items:
                if item.key == "goal":
                    bus.publish("events", {"kind": "rejected", "key": "goal"})

        bus = Bus(settings, "ev", asyncio.get_running_loop(), handler)
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        answered = 0
        try:
            goal = client.declare_publisher("robot/ev/goal")
            _until(lambda: goal.matching_status.matching, "the bus's goal subscriber")
            for _ in range(rounds):
                got: list[bytes] = []
                sub = client.declare_subscriber("robot/ev/events",
                                                lambda s, got=got: got.append(b""))
                goal.put(b"{}")  # right after the subscribe, as robotctl does
                deadline = time.monotonic() + 2
                while not got and time.monotonic() < deadline:
                    await asyncio.sleep(0.005)
                answered += bool(got)
                sub.undeclare()
                # the next round subscribes anew: wait until the bus has seen this one go
                await asyncio.wait_for(_wait_for(lambda: not bus._watched["events"]), 20)
            return answered, bus.stats.publish_errors
        finally:
            client.close()
            bus.close()

    answered, errors = asyncio.run(main())
    assert (answered, errors) == (rounds, 0)


def test_one_clients_samples_on_two_keys_keep_their_order() -> None:
    """Each subscriber's callback ran on its own thread, so a release then an e-stop put by
    one client reached the queue in either order: handled e-stop first (a no-op while latched),
    the release then left the robot released (17 of 100 on a real daemon)."""
    settings = _settings()
    pairs = 300

    async def main() -> list[str]:
        got: list[str] = []
        bus = Bus(settings, "ord", asyncio.get_running_loop(),
                  lambda items: got.extend(f"{it.key}:{it.payload!r}" for it in items))
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        stop_busy = threading.Event()

        def busy() -> None:  # holds the GIL in bursts, as the loop's ticks do
            while not stop_busy.is_set():
                deadline = time.perf_counter() + 0.002
                while time.perf_counter() < deadline:
                    pass
                time.sleep(0.0005)

        spinner = threading.Thread(target=busy)
        spinner.start()
        try:
            pubs = {k: client.declare_publisher(f"robot/ord/{k}",
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in ("release", "estop")}
            _until(lambda: all(p.matching_status.matching for p in pubs.values()),
                   "the bus's subscriber")
            for i in range(pairs):
                pubs["release"].put(str(i))
                pubs["estop"].put(str(i))
            await asyncio.wait_for(_wait_for(lambda: len(got) == 2 * pairs), 30)
            return got
        finally:
            stop_busy.set()
            spinner.join()
            client.close()
            bus.close()

    got = asyncio.run(main())
    expected = [f"{k}:{str(i).encode()!r}" for i in range(pairs) for k in ("release", "estop")]
    assert got == expected


def test_a_stop_and_an_estop_past_a_full_queue_come_last_with_their_payload() -> None:
    """An e-stop past a full queue raised a flag that the handling of an earlier e-stop in the
    same backlog cleared: e-stop, release, 4096 cmd_vel, e-stop ended released."""
    from robotd.bus import QUEUE_LIMIT

    settings = _settings()

    async def main() -> tuple[list[Inbound], int]:
        batches: list[list[Inbound]] = []
        bus = Bus(settings, "full", asyncio.get_running_loop(), batches.append)
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            pubs = {k: client.declare_publisher(f"robot/full/{k}",  # BLOCK: none lost on the way
                                                congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in ("estop", "release", "cmd_vel", "stop")}
            _until(lambda: all(p.matching_status.matching for p in pubs.values()),
                   "the bus's subscriber")
            # The loop is blocked (sync code) all along: nothing drains.
            pubs["estop"].put("A")
            pubs["release"].put("R")
            for _ in range(QUEUE_LIMIT):
                pubs["cmd_vel"].put("{}")
            pubs["stop"].put("S")
            pubs["estop"].put("B")
            pubs["cmd_vel"].put("{}")  # dropped, as any other input past a full queue
            _until(lambda: bus.stats.dropped_queue_full == 2 + 1
                   and len(bus._kept_past_full) == 2,
                   lambda: f"the queue full, stop and e-stop kept: {bus.stats}, {len(bus._queue)},"
                   f" {list(bus._kept_past_full)}")
            bus.drain()
            return [it for batch in batches for it in batch], bus.stats.dropped_queue_full
        finally:
            client.close()
            bus.close()

    items, dropped = asyncio.run(main())
    assert [(it.key, it.payload) for it in items[:2]] == [("estop", b"A"), ("release", b"R")]
    assert len(items) == QUEUE_LIMIT + 2
    assert [(it.key, it.payload) for it in items[-2:]] == [("stop", b"S"), ("estop", b"B")]
    assert dropped == 2 + 1  # the cmd_vel beyond the limit (A and R took two places)


def test_a_put_on_a_wildcard_reaches_the_inputs_it_names() -> None:
    """robot/*/estop, every robot's e-stop, had latched through the e-stop's own subscriber;
    with one subscriber for all inputs it was cut by the prefix's length and dropped."""
    settings = _settings()

    async def main() -> list[str]:
        got: list[str] = []
        bus = Bus(settings, "wild", asyncio.get_running_loop(),
                  lambda items: got.extend(it.key for it in items))
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            probe = client.declare_publisher("robot/wild/estop")
            _until(lambda: probe.matching_status.matching, "the bus's subscriber")
            client.put("robot/*/estop", b'{"reason": "fleet"}')
            client.put("robot/wild/odom", b"{}")  # another daemon's output: no input
            client.put("robot/wild/stop", b"")  # a marker: all before it was handled
            await asyncio.wait_for(_wait_for(lambda: "stop" in got), 20)
            return got
        finally:
            client.close()
            bus.close()

    assert asyncio.run(main()) == ["estop", "stop"]
