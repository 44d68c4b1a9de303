"""A Foxglove WebSocket protocol client written from the protocol's spec (not the SDK).

Subprotocol ``foxglove.sdk.v1``. Text frames are JSON with an ``op``; binary frames start
with an opcode byte: server -> client 0x01 message data (u32 subscription id, u64 log time,
payload), 0x03 service call response (u32 service id, u32 call id, u32 encoding length,
encoding, payload); client -> server 0x01 message data (u32 client channel id, payload), 0x02
service call request (same layout as the response). Integers little-endian.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Message:
    topic: str
    log_time: int
    payload: bytes


@dataclass
class ServiceAnswer:
    ok: bool
    payload: bytes = b""
    message: str = ""


@dataclass
class FoxgloveClient:
    ws: Any
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    statuses: list[dict[str, Any]] = field(default_factory=list)
    messages: list[Message] = field(default_factory=list)
    _subs: dict[int, str] = field(default_factory=dict)
    _ids: Any = field(default_factory=lambda: itertools.count(1))
    _params: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    _calls: dict[int, ServiceAnswer] = field(default_factory=dict)
    _reader: asyncio.Task[None] | None = None
    _changed: asyncio.Event = field(default_factory=asyncio.Event)

    @classmethod
    async def connect(cls, url: str) -> FoxgloveClient:
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=2**24)
        client = cls(ws)
        client._reader = asyncio.create_task(client._read())
        return client

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader
        await self.ws.close()

    # ------------------------------------------------------------------ reading

    async def _read(self) -> None:
        async for frame in self.ws:
            if isinstance(frame, bytes):
                self._binary(frame)
            else:
                self._text(json.loads(frame))
            self._changed.set()

    def _text(self, msg: dict[str, Any]) -> None:
        op = msg["op"]
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            gone = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
        elif op == "advertiseServices":
            for svc in msg["services"]:
                self.services[svc["name"]] = svc
        elif op == "status":
            self.statuses.append(msg)
        elif op == "parameterValues":
            self._params[msg.get("id") or ""] = msg["parameters"]
        elif op == "serviceCallFailure":
            self._calls[msg["callId"]] = ServiceAnswer(False, message=msg["message"])

    def _binary(self, frame: bytes) -> None:
        op = frame[0]
        if op == 0x01:
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = self._subs.get(sub)
            if topic is not None:
                self.messages.append(Message(topic, log_time, frame[13:]))
        elif op == 0x03:
            _service, call, n = struct.unpack_from("<III", frame, 1)
            self._calls[call] = ServiceAnswer(True, payload=frame[13 + n:])

    async def wait_for(self, predicate: Callable[[], Any], timeout: float = 10.0,
                       what: str = "condition") -> Any:
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {what}")
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), min(left, 0.5))

    # ------------------------------------------------------------------ requests

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub = next(self._ids)
            self._subs[sub] = topic
            subs.append({"id": sub, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]

    async def advertise(self, topic: str, encoding: str = "json",
                        schema_name: str = "geometry_msgs/msg/Twist") -> int:
        cid = next(self._ids)
        await self.ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": cid, "topic": topic, "encoding": encoding, "schemaName": schema_name}]}))
        return cid

    async def publish(self, channel_id: int, payload: bytes) -> None:
        await self.ws.send(b"\x01" + struct.pack("<I", channel_id) + payload)

    async def get_parameters(self, names: list[str]) -> list[dict[str, Any]]:
        rid = f"get-{next(self._ids)}"
        await self.ws.send(json.dumps({"op": "getParameters", "parameterNames": names,
                                       "id": rid}))
        await self.wait_for(lambda: rid in self._params, what="parameterValues")
        return self._params[rid]

    async def set_parameters(self, params: list[dict[str, Any]]) -> list[dict[str, Any]]:
        rid = f"set-{next(self._ids)}"
        await self.ws.send(json.dumps({"op": "setParameters", "parameters": params,
                                       "id": rid}))
        await self.wait_for(lambda: rid in self._params, what="parameterValues")
        return self._params[rid]

    async def call(self, service: str, payload: bytes = b"{}",
                   encoding: str = "json") -> ServiceAnswer:
        call = next(self._ids)
        enc = encoding.encode()
        sid = self.services[service]["id"]
        await self.ws.send(b"\x02" + struct.pack("<III", sid, call, len(enc)) + enc + payload)
        return await self.wait_for(lambda: self._calls.get(call), what=f"{service} answer")

    def status_texts(self) -> list[str]:
        return [s["message"] for s in self.statuses]
