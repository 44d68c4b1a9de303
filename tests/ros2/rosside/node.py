"""An emulated ROS 2 node on rmw_zenoh, for tests. Runs in the side venv (eclipse-zenoh 1.6.2,
the version rmw_zenoh vendors, plus rosbags and xxhash); imports nothing of robotd, so the
wire format is checked by a second, independent reading of rmw_zenoh's sources.

Like rmw_zenoh_cpp it is a client of the router (never listening, no scouting), keeps its
graph from the ``@ros2_lv`` liveliness tokens, subscribes to each discovered publisher's data
key, drops samples without the attachment, checks the attachment's GID against the
publisher's token and decodes the CDR. It publishes with attachments on demand.

Driven by JSON lines on stdin, answers one JSON line each on stdout:
  {"op": "graph"}  {"op": "stats"}
  {"op": "advertise", "topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist",
   "hash": optional override, "qos": optional}
  {"op": "publish", "id": N, "msg": {...} or "raw": "<hex>", "attachment": "ok"|"none"|"short",
   "count": 1, "interval": 0.0}
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time
from typing import Any

import numpy as np
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
ADMIN = "@ros2_lv"
DEFAULT_QOS = "::,10:,:,:,,"


def gid_of(token: str) -> bytes:
    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & (2**64 - 1), h >> 64)


def dds_name(ros_name: str) -> str:
    pkg, kind, name = ros_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_name(dds: str) -> str:
    pkg, kind, _dds, name = dds.split("::")
    return f"{pkg}/{kind}/{name[:-1]}"


def to_plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list):
        return [to_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: to_plain(getattr(value, k)) for k in value.__dataclass_fields__
                if k != "__msgtype__"}
    return value


def build(type_name: str, data: dict[str, Any]) -> Any:
    """A message from a nested dict, field by field through the type store's definitions."""
    cls = STORE.types[type_name]
    kwargs = {}
    for field, (kind, spec) in STORE.fielddefs[type_name][1]:
        value = data.get(field)
        if kind == 2:  # a named message type
            kwargs[field] = build(spec, value or {})
        elif kind == 1:  # a base type
            default: Any = "" if spec[0] == "string" else 0
            if spec[0] in ("float32", "float64"):
                default, value = 0.0, None if value is None else float(value)
            kwargs[field] = value if value is not None else default
        else:  # arrays/sequences of base types
            kwargs[field] = np.asarray(value or [], dtype=np.float64)
    return cls(**kwargs)


class Node:
    def __init__(self, router: str, domain: int, name: str) -> None:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([router]))
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(cfg)
        self.domain = domain
        self.zid = str(self.session.info.zid())
        self.name = name
        self.lock = threading.Lock()
        self.tokens: dict[str, list[str]] = {}
        self.subscribed: dict[str, Any] = {}
        self.stats: dict[str, dict[str, Any]] = {}
        self.entities: list[Any] = []
        self.advertised: list[dict[str, Any]] = []
        self.next_id = 1
        node_token = f"{ADMIN}/{domain}/{self.zid}/0/0/NN/%/%/{name}"
        self.entities.append(self.session.liveliness().declare_token(node_token))
        self.entities.append(self.session.liveliness().declare_subscriber(
            f"{ADMIN}/{domain}/**", self.on_token, history=True))

    # -------------------------------------------------------------- graph

    def on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        parts = key.split("/")
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.tokens.pop(key, None)
                return
            self.tokens[key] = parts
            if len(parts) >= 13 and parts[5] == "MP" and parts[2] != self.zid:
                topic = parts[9].replace("%", "/")
                data_key = f"{parts[1]}/{topic.strip('/')}/{parts[10]}/{parts[11]}"
                if data_key not in self.subscribed:
                    self.subscribed[data_key] = self.session.declare_subscriber(
                        data_key, lambda s, t=topic, d=parts[10]: self.on_data(t, d, s))

    def graph(self) -> dict[str, Any]:
        nodes, pubs, subs = [], [], []
        with self.lock:
            for key, parts in self.tokens.items():
                entry = {"zid": parts[2], "namespace": parts[7].replace("%", "/"),
                         "node": parts[8], "token": key}
                if parts[5] == "NN":
                    nodes.append(entry)
                elif parts[5] in ("MP", "MS"):
                    entry.update(topic=parts[9].replace("%", "/"), type=ros_name(parts[10]),
                                 dds=parts[10], hash=parts[11], qos=parts[12])
                    (pubs if parts[5] == "MP" else subs).append(entry)
        return {"nodes": nodes, "publishers": pubs, "subscriptions": subs}

    # -------------------------------------------------------------- data in

    def on_data(self, topic: str, dds: str, sample: zenoh.Sample) -> None:
        with self.lock:
            st = self.stats.setdefault(topic, {"count": 0, "no_attachment": 0, "bad_gid": 0,
                                               "decode_errors": 0, "seq_gaps": 0,
                                               "last": [], "last_seq": None})
            if sample.attachment is None:
                st["no_attachment"] += 1  # rmw_zenoh drops these
                return
            raw = sample.attachment.to_bytes()
            if len(raw) != 33 or raw[16] != 16:
                st["no_attachment"] += 1
                return
            seq, source_ns = struct.unpack_from("<qq", raw)
            gid = raw[17:]
            publisher_gids = {gid_of(k) for k, p in self.tokens.items()
                              if len(p) >= 13 and p[5] == "MP"
                              and p[9].replace("%", "/") == topic}
            if gid not in publisher_gids:
                st["bad_gid"] += 1
            if st["last_seq"] is not None and seq != st["last_seq"] + 1:
                st["seq_gaps"] += 1
            st["last_seq"] = seq
        try:
            message = STORE.deserialize_cdr(sample.payload.to_bytes(), ros_name(dds))
        except Exception:  # the point: count what does not decode
            with self.lock:
                st["decode_errors"] += 1
            return
        with self.lock:
            st["count"] += 1
            st["last"] = [*st["last"][-49:], {"source_ns": source_ns, "seq": seq,
                                              "msg": to_plain(message)}]

    def get_stats(self) -> dict[str, Any]:
        with self.lock:
            return json.loads(json.dumps(self.stats))

    # -------------------------------------------------------------- data out

    def advertise(self, topic: str, type_name: str, type_hash: str | None,
                  qos: str | None) -> dict[str, Any]:
        eid = self.next_id
        self.next_id += 1
        dds = dds_name(type_name)
        hash_ = type_hash or STORE.hash_rihs01(type_name)
        token = (f"{ADMIN}/{self.domain}/{self.zid}/0/{eid}/MP/%/%/{self.name}/"
                 f"{topic.replace('/', '%')}/{dds}/{hash_}/{qos or DEFAULT_QOS}")
        key = f"{self.domain}/{topic.strip('/')}/{dds}/{hash_}"
        self.entities.append(self.session.liveliness().declare_token(token))
        publisher = self.session.declare_publisher(key)
        self.advertised.append({"publisher": publisher, "gid": gid_of(token), "seq": 1,
                                "type": type_name})
        return {"id": len(self.advertised) - 1, "key": key, "token": token}

    def publish(self, index: int, msg: dict[str, Any] | None, raw: str | None,
                attachment: str, count: int, interval: float) -> dict[str, Any]:
        pub = self.advertised[index]
        payload = (bytes.fromhex(raw) if raw is not None
                   else bytes(STORE.serialize_cdr(build(pub["type"], msg or {}), pub["type"])))
        for _ in range(count):
            att = struct.pack("<qqB", pub["seq"], time.time_ns(), 16) + pub["gid"]
            pub["seq"] += 1
            if attachment == "none":
                pub["publisher"].put(payload)
            else:
                pub["publisher"].put(payload, attachment=att[:20] if attachment == "short"
                                     else att)
            if interval:
                time.sleep(interval)
        return {"sent": count}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--router", required=True)
    parser.add_argument("--domain", type=int, default=0)
    parser.add_argument("--name", default="rosside")
    args = parser.parse_args()
    node = Node(args.router, args.domain, args.name)
    print(json.dumps({"ok": True, "ready": True, "zid": node.zid}), flush=True)
    for line in sys.stdin:
        try:
            req = json.loads(line)
            op = req["op"]
            if op == "graph":
                out = node.graph()
            elif op == "stats":
                out = node.get_stats()
            elif op == "advertise":
                out = node.advertise(req["topic"], req["type"], req.get("hash"), req.get("qos"))
            elif op == "publish":
                out = node.publish(req["id"], req.get("msg"), req.get("raw"),
                                   req.get("attachment", "ok"), req.get("count", 1),
                                   req.get("interval", 0.0))
            elif op == "now":
                out = {"ns": time.time_ns()}
            else:
                raise ValueError(f"unknown op {op!r}")
            print(json.dumps({"ok": True, **out}, allow_nan=True), flush=True)
        except Exception as exc:  # report to the test, keep serving
            print(json.dumps({"ok": False, "error": f"{type(exc).__name__}: {exc}"}), flush=True)
    node.session.close()


if __name__ == "__main__":
    main()
