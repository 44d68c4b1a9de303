"""The Zenoh hand-off: callbacks only queue; one wake-up per burst; queries answered on the loop."""

from __future__ import annotations

import asyncio
import json
import time

import zenoh

from robotd.bus import Bus, Inbound, zenoh_config
from robotd.config import ZenohSettings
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


def test_burst_is_one_wakeup_and_queries_are_answered_on_the_loop() -> None:
    settings = _settings()

    async def main() -> tuple[list[list[Inbound]], Bus, list[tuple[bool, bytes]]]:
        batches: list[list[Inbound]] = []
        loop = asyncio.get_running_loop()
        bus: Bus

        def handler(items: list[Inbound]) -> None:
            batches.append(items)
            for item in items:
                if item.query is not None:
                    bus.reply(item.query, {"size": item.size})

        bus = Bus(settings, "unit", loop, handler)
        bus.open()
        bus.declare()
        client = zenoh.open(client_config(settings.listen[0]))
        try:
            await asyncio.sleep(0.3)  # subscriptions propagate
            # The loop is blocked for the whole burst (this is sync code): every sample
            # lands in the deque and exactly one wake-up is scheduled.
            for i in range(50):
                client.put("robot/unit/cmd_vel", json.dumps({"i": i}))
            client.put("robot/unit/stop", b"")
            client.put("robot/unit/goal", b"x" * (MAX_PAYLOAD_BYTES + 1))
            time.sleep(0.5)
            assert bus.stop_flag.is_set()  # raised on the Zenoh thread already
            assert batches == []
            await asyncio.sleep(0.2)
            answers: list[tuple[bool, bytes]] = []

            def ask() -> None:
                for r in client.get("robot/unit/config", payload=b'{"a": 1}', timeout=5):
                    answers.append((r.ok is not None, (r.ok or r.err).payload.to_bytes()))

            await asyncio.to_thread(ask)
            return batches, bus, answers
        finally:
            client.close()
            bus.close()

    batches, bus, answers = asyncio.run(main())
    first = batches[0]
    # In order per key (samples of different keys are not ordered with respect to each other).
    assert [json.loads(it.payload)["i"] for it in first if it.key == "cmd_vel"] == list(range(50))
    assert sorted(it.key for it in first if it.key != "cmd_vel") == ["goal", "stop"]
    oversized = next(it for it in first if it.key == "goal")
    assert oversized.payload is None and oversized.size == MAX_PAYLOAD_BYTES + 1
    assert bus.stats.wakeups == 2  # the burst, then the query
    assert answers == [(True, b'{"size": 8}')]


def test_publish_never_raises_after_close() -> None:
    async def main() -> None:
        bus = Bus(_settings(), "unit2", asyncio.get_running_loop(), lambda items: None)
        bus.open()
        bus.declare()
        bus.publish("odom", {"x": 1.0})
        bus.publish("odom", {"x": float("nan")})  # not JSON: counted, not raised
        assert bus.stats.publish_errors == 1
        bus.close()
        bus.close()  # idempotent
        bus.publish("odom", {"x": 1.0})

    asyncio.run(main())
