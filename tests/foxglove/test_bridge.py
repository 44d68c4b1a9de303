"""The server in-process, on the daemon's real CommandPort and Inbox (no controller): what a
watch-only server refuses, malformed protocol frames, and a flood of client messages."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from robotd.commands import CommandPort
from robotd.config import Settings
from robotd.foxglove.server import QUEUE_LIMIT, FoxgloveBridge
from robotd.inbox import Inbox

from .wsclient import FoxgloveClient

TWIST = b'{"linear": {"x": 0.1, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": 0}}'


class Port:
    """The real port, recording what it announces and records."""

    def __init__(self) -> None:
        self.settings = Settings.model_validate({"foxglove": {"listen": "127.0.0.1:0"}})
        self.inbox = Inbox()
        self.events: list[tuple[str, str, dict[str, Any] | None]] = []
        self.port = CommandPort(self.inbox, self.settings,
                                lambda: self.settings.controller, self.announce,
                                lambda topic, payload: None)

    def announce(self, kind: str, text: str, *, key: str | None = None,
                 data: dict[str, Any] | None = None) -> None:
        self.events.append((kind, text, data))


def serve(body: Callable[[FoxgloveBridge, Port, FoxgloveClient], Awaitable[None]],
          control: bool = True) -> Port:
    port = Port()

    async def main() -> None:
        bridge = FoxgloveBridge(port.settings, port.port, asyncio.get_running_loop(),
                                logging.getLogger("test"))
        bridge.control = control  # as [foxglove] allow_control says
        number = bridge.start()
        try:
            client = await FoxgloveClient.connect(f"ws://127.0.0.1:{number}")
            try:
                await client.wait_for(lambda: "/tf" in client.channels, what="advertise")
                await body(bridge, port, client)
            finally:
                await client.close()
        finally:
            bridge.close()

    asyncio.run(main())
    return port


def test_a_watch_only_server_offers_no_control_and_refuses_it() -> None:
    async def body(bridge: FoxgloveBridge, port: Port, c: FoxgloveClient) -> None:
        assert "clientPublish" not in c.server_info["capabilities"]
        assert "services" not in c.server_info["capabilities"]
        assert not c.services
        got = await c.get_parameters(["controller.pid_left.kp"])
        assert got[0]["value"] == 6.0  # watching includes the parameters
        back = await c.set_parameters([{"name": "controller.pid_left.kp", "value": 9.0}])
        assert back[0]["value"] == 6.0
        await c.wait_for(lambda: any("parameters: control is off" in s
                                     for s in c.status_texts()), what="the set refused")
        # Without clientPublish the SDK itself ignores a client channel.
        cid = await c.advertise("/cmd_vel")
        await c.publish(cid, TWIST)
        await c.wait_for(lambda: any(f"Unknown channel ID: {cid}" in s
                                     for s in c.status_texts()), what="the message ignored")

    port = serve(body, control=False)
    assert port.inbox.take(0.0).commands == ()
    assert port.port.revision == 0  # no config change went through
    refused = [e for e in port.events if e[0] == "rejected"]
    assert refused and all(e[2] == {"source": "foxglove"} for e in refused)


def test_malformed_protocol_frames_leave_the_server_serving() -> None:
    async def body(bridge: FoxgloveBridge, port: Port, c: FoxgloveClient) -> None:
        assert bridge.server is not None
        url = f"ws://127.0.0.1:{bridge.server.port}"
        for frame in ("not json", '{"op": "nope"}', '{"op": "subscribe"}', "[]"):
            await c.ws.send(frame)
        await c.ws.send(b"\x07garbage")
        await asyncio.sleep(0.5)
        other = await FoxgloveClient.connect(url)
        try:
            await other.wait_for(lambda: "/tf" in other.channels, what="a second client")
            got = await other.get_parameters(["controller.pid_left.kp"])
            assert got[0]["value"] == 6.0
        finally:
            await other.close()

    port = serve(body)
    assert port.inbox.take(0.0).commands == ()


def test_a_flood_is_capped_and_every_message_accounted_for() -> None:
    total = QUEUE_LIMIT * 4
    seen: dict[str, int] = {}

    async def body(bridge: FoxgloveBridge, port: Port, c: FoxgloveClient) -> None:
        cid = await c.advertise("/cmd_vel")
        frame = b"\x01" + cid.to_bytes(4, "little") + TWIST
        for _ in range(total):  # as fast as the socket takes them, no tick in between
            await c.ws.send(frame)
        cap = port.inbox.params.max_commands_per_tick

        def settled() -> bool:
            refused = port.inbox.counters.dropped_flood
            return cap + refused + bridge.handover.dropped == total

        await c.wait_for(settled, what="every message accepted, refused or dropped")
        seen["dropped"] = bridge.handover.dropped
        bridge.on_status({"stamp": 0.0})

    port = serve(body)
    batch = port.inbox.take(0.0)
    *motion, last = batch.commands
    assert len(motion) == port.inbox.params.max_commands_per_tick
    assert type(last).__name__ == "Stop"  # owed when the client left with its stream live
    if seen["dropped"]:  # the handover overflowed: announced with the count
        assert any(f"{seen['dropped']} client messages dropped" in e[1] for e in port.events)



def test_control_is_off_unless_asked_for_on_loopback_too() -> None:
    """The protocol has no authentication and the SDK cannot check a browser's Origin: a web
    page open in any browser that reaches the server could otherwise drive and release."""
    loop = asyncio.new_event_loop()
    try:
        for allow, control in ((None, False), (False, False), (True, True)):
            cfg = {"listen": "127.0.0.1:0"} | ({} if allow is None else {"allow_control": allow})
            settings = Settings.model_validate({"foxglove": cfg})
            bridge = FoxgloveBridge(settings, Port().port, loop, logging.getLogger("test"))
            assert bridge.control is control
    finally:
        loop.close()



def test_a_clients_own_topic_names_never_become_status_keys() -> None:
    async def body(bridge: FoxgloveBridge, port: Port, c: FoxgloveClient) -> None:
        for k in range(40):
            cid = await c.advertise(f"/bogus/{k}/" + "x" * 300)
            await c.publish(cid, TWIST)
        await c.wait_for(lambda: sum(port.port.rejected.values()) >= 80, what="80 refusals")

    port = serve(body)
    assert set(port.port.rejected) == {"advertise", "message"}  # not 40 keys of the client's
    assert all(len(text) < 400 for kind, text, _ in port.events if kind == "rejected")


def test_a_parameter_set_is_answered_without_waiting_for_the_loop() -> None:
    """The SDK's thread gets its answer at once (it used to wait for the loop, up to 2 s, and a
    client setting parameters in a loop starved another client's e-stop call)."""
    import threading
    import time

    from foxglove import Parameter

    port = Port()
    loop = asyncio.new_event_loop()
    try:
        bridge = FoxgloveBridge(port.settings, port.port, loop, logging.getLogger("test"))
        bridge.control = True
        answers: list[Any] = []

        def sdk_thread() -> None:  # the loop is not running: nothing on it can answer
            answers.append(bridge.set_parameters(1, [Parameter("controller.pid_left.kp",
                                                               value=7.5)]))
            answers.append(bridge.set_parameters(1, [Parameter("controller.pid_left.kd",
                                                               value=-3.0)]))

        thread = threading.Thread(target=sdk_thread)
        thread.start()
        thread.join(5.0)
        assert not thread.is_alive(), "set_parameters waited for the loop"
        assert answers[0][0].get_value() == 7.5  # the value the next tick applies
        assert answers[1][0].get_value() == 0.0  # refused: the live value
        assert port.port.revision == 0  # nothing applied yet: the loop has not run
        deadline = time.monotonic() + 5.0
        while port.port.revision == 0 and time.monotonic() < deadline:
            loop.run_until_complete(asyncio.sleep(0.01))  # the loop takes the hand-over
        assert port.port.revision == 1
        assert port.port.live_params().pid_left.kp == 7.5
        kinds = [e[0] for e in port.events]
        assert kinds.count("config_changed") == 1 and kinds.count("config_rejected") == 1
    finally:
        loop.close()


def test_bad_parameter_sets_in_a_loop_stay_within_the_handovers_bound() -> None:
    """Their refusals went the never-drop way: a client sending bad sets in a loop grew it
    without bound and crowded out other clients' cmd_vel; a stop still always goes."""
    from foxglove import Parameter

    from robotd.foxglove.server import QUEUE_LIMIT

    port = Port()
    loop = asyncio.new_event_loop()
    try:
        bridge = FoxgloveBridge(port.settings, port.port, loop, logging.getLogger("test"))
        bridge.control = True
        bad = [Parameter("controller.nope", value=1.0)]
        for _ in range(QUEUE_LIMIT * 3):  # the loop is not running: nothing drains
            bridge.set_parameters(1, bad)
        assert bridge.handover.dropped == QUEUE_LIMIT * 2
        request = type("Request", (), {"service_name": "stop", "client_id": 1,
                                       "payload": b""})()
        bridge.call(request)  # type: ignore[arg-type]
        assert bridge.handover.dropped == QUEUE_LIMIT * 2  # not dropped
    finally:
        loop.close()


def test_a_flood_of_parameter_sets_resends_the_parameters_once_a_tick() -> None:
    """Each set became a config change (or a refusal) that re-sent every parameter to every
    client, 2.5 ms each: 5000 sets held the loop 3 s without a tick."""
    from foxglove import Parameter

    from robotd.commands import CONFIG_CHANGES_PER_SECOND

    port = Port()
    loop = asyncio.new_event_loop()
    try:
        bridge = FoxgloveBridge(port.settings, port.port, loop, logging.getLogger("test"))
        bridge.control = True
        sent: list[int] = []
        bridge.server = type("Server", (), {  # type: ignore[assignment]
            "publish_parameter_values": lambda _self, values: sent.append(len(values))})()
        for k in range(200):
            bridge.set_parameters(1, [Parameter("controller.cmd_timeout",
                                                value=0.5 if k % 2 else 0.6)])
        loop.run_until_complete(asyncio.sleep(0))  # the hand-over's drain
        assert port.port.revision == CONFIG_CHANGES_PER_SECOND  # the rest refused, counted
        assert sent == []  # nothing re-sent per set ...
        for event in (e for e in port.events if e[0] == "config_changed"):
            bridge.on_event({"kind": event[0], "text": event[1]})
        bridge.send_parameters()  # what each tick does first
        bridge.send_parameters()
        assert len(sent) == 1  # ... but once, at the next tick
    finally:
        bridge.server = None
        loop.close()
