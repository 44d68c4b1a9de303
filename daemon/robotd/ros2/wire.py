"""rmw_zenoh's wire conventions: data keys, liveliness tokens, QoS strings, GIDs, attachments.

Pure: strings and bytes in, strings and bytes out. Written from rmw_zenoh's sources
(``liveliness_utils.cpp``, ``attachment_helpers.cpp``, ``qos.cpp``, ``rmw_publisher_data.cpp``;
docs/ros2.md names the releases checked):

- data key ``<domain>/<topic without leading/trailing '/'>/<dds type>/<RIHS01_hash>``;
- liveliness token ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/
  <node>`` and, for a publisher or subscription, ``/<topic>/<dds type>/<hash>/<qos>``; names are
  mangled ('/' -> '%') so that an empty namespace ('/') is still a non-empty chunk;
- QoS string ``rel:dur:hist,depth:deadline_s,ns:lifespan_s,ns:liveliness,lease_s,ns`` where a
  value equal to rmw_zenoh's default is left empty;
- GID: XXH3-128 of the token, low 64 bits then high 64 bits, each little-endian;
- attachment: int64 sequence number, int64 source time (Unix ns), then the 16-byte GID as a
  sequence (a LEB128 length byte 16, then the bytes): 33 bytes, little-endian.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import StrEnum

import xxhash

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")

# rmw's enum values (rmw/types.h), as they appear in the QoS string.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42
"""rmw_zenoh's default depth: a depth of 42 is written as an empty field."""


class WireError(ValueError):
    """A key, token or attachment that does not follow rmw_zenoh's format."""


class Entity(StrEnum):
    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


@dataclass(frozen=True, slots=True)
class Qos:
    """The QoS policies robotd uses; deadline, lifespan and liveliness stay at the defaults
    (infinite, automatic), which rmw_zenoh writes as empty fields."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10


def _field(value: int, default: int) -> str:
    return "" if value == default else str(value)


def qos_string(qos: Qos) -> str:
    return (
        f"{_field(qos.reliability, RELIABLE)}:{_field(qos.durability, VOLATILE)}:"
        f"{_field(qos.history, KEEP_LAST)},{_field(qos.depth, DEFAULT_DEPTH)}:,:,:,,"
    )


def parse_qos(text: str) -> Qos:
    """The reliability, durability, history and depth of a token's QoS string."""
    parts = text.split(":")
    if len(parts) < 6:
        raise WireError(f"QoS {text!r}: {len(parts)} ':'-separated fields, expected 6")
    history = parts[2].split(",")
    if len(history) < 2:
        raise WireError(f"QoS {text!r}: history field {parts[2]!r} is not 'kind,depth'")

    def number(field: str, default: int) -> int:
        if field == "":
            return default
        if not field.isdigit():
            raise WireError(f"QoS {text!r}: {field!r} is not a number")
        return int(field)

    return Qos(
        reliability=number(parts[0], RELIABLE),
        durability=number(parts[1], VOLATILE),
        history=number(history[0], KEEP_LAST),
        depth=number(history[1], DEFAULT_DEPTH),
    )


def mangle(name: str) -> str:
    return name.replace("/", "%")


def demangle(name: str) -> str:
    return name.replace("%", "/")


def resolve(namespace: str, topic: str) -> str:
    """The fully qualified name of ``topic``: absolute names stay, relative ones go under
    the node's namespace ("" or "/a/b")."""
    if topic.startswith("/"):
        return topic
    return f"{namespace.rstrip('/')}/{topic}"


def data_key(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    return f"{domain_id}/{topic.strip('/')}/{dds_type}/{type_hash}"


@dataclass(frozen=True, slots=True)
class TopicInfo:
    name: str
    """Fully qualified, e.g. ``/odom``."""
    dds_type: str
    """e.g. ``nav_msgs::msg::dds_::Odometry_``."""
    type_hash: str
    """``RIHS01_<64 hex digits>``."""
    qos: Qos


@dataclass(frozen=True, slots=True)
class Token:
    """One entity of the ROS graph, as its liveliness token describes it."""

    domain_id: int
    zid: str
    nid: str
    eid: str
    entity: Entity
    enclave: str
    namespace: str
    node: str
    topic: TopicInfo | None = None

    def key(self) -> str:
        parts = [
            ADMIN_SPACE,
            str(self.domain_id),
            self.zid,
            self.nid,
            self.eid,
            self.entity.value,
            mangle(self.enclave),
            mangle(self.namespace or "/"),
            mangle(self.node),
        ]
        if self.topic is not None:
            parts += [
                mangle(self.topic.name),
                mangle(self.topic.dds_type),
                mangle(self.topic.type_hash),
                qos_string(self.topic.qos),
            ]
        return "/".join(parts)


def parse_token(key: str) -> Token:
    """A liveliness key back into a :class:`Token`; extra trailing chunks (fields newer
    releases may add) are ignored."""
    parts = key.split("/")
    if len(parts) < 9:
        raise WireError(f"token {key!r}: {len(parts)} chunks, expected at least 9")
    if parts[0] != ADMIN_SPACE:
        raise WireError(f"token {key!r}: not under {ADMIN_SPACE}")
    if any(not p for p in parts):
        raise WireError(f"token {key!r}: empty chunk")
    try:
        entity = Entity(parts[5])
    except ValueError:
        raise WireError(f"token {key!r}: unknown entity {parts[5]!r}") from None
    if not parts[1].isdigit():
        raise WireError(f"token {key!r}: domain {parts[1]!r} is not a number")
    topic = None
    if entity is not Entity.NODE:
        if len(parts) < 13:
            raise WireError(f"token {key!r}: a {entity.value} token needs 13 chunks")
        topic = TopicInfo(
            demangle(parts[9]), demangle(parts[10]), demangle(parts[11]), parse_qos(parts[12])
        )
    namespace = demangle(parts[7])
    return Token(
        domain_id=int(parts[1]),
        zid=parts[2],
        nid=parts[3],
        eid=parts[4],
        entity=entity,
        enclave=demangle(parts[6]),
        namespace="" if namespace == "/" else namespace,
        node=demangle(parts[8]),
        topic=topic,
    )


def gid(token_key: str) -> bytes:
    """The entity's GID as rmw_zenoh derives it from the token: XXH3-128 stored as its low
    then high 64-bit halves in little-endian order, i.e. the canonical digest reversed."""
    return xxhash.xxh3_128_digest(token_key.encode())[::-1]


@dataclass(frozen=True, slots=True)
class Attachment:
    sequence: int
    source_time_ns: int
    gid: bytes


def encode_attachment(sequence: int, source_time_ns: int, source_gid: bytes) -> bytes:
    if len(source_gid) != GID_SIZE:
        raise WireError(f"GID of {len(source_gid)} bytes, expected {GID_SIZE}")
    return _ATTACHMENT.pack(sequence, source_time_ns, GID_SIZE, source_gid)


def check_attachment_size(size: int | None) -> None:
    """WireError unless an attachment of `size` bytes (None: none) can be rmw_zenoh's."""
    if size is None:
        raise WireError("no attachment (rmw_zenoh sends sequence number, time and GID)")
    if size != ATTACHMENT_SIZE:
        raise WireError(f"attachment of {size} bytes, expected {ATTACHMENT_SIZE}")


def decode_attachment(data: bytes | None) -> Attachment:
    check_attachment_size(None if data is None else len(data))
    assert data is not None
    sequence, stamp, length, source_gid = _ATTACHMENT.unpack(data)
    if length != GID_SIZE:
        raise WireError(f"attachment GID length {length}, expected {GID_SIZE}")
    return Attachment(sequence, stamp, source_gid)
