"""What the operator reads about the device: version mismatches and rejected requests."""

from __future__ import annotations

from .messages import PROTOCOL_VERSION, Error, ErrorCode, Hello, MessageType


def version_mismatch(port: str, hello: Hello | None) -> str:
    if hello is None:
        return f"version mismatch: device on {port} rejected protocol {PROTOCOL_VERSION}"
    return (
        f"version mismatch: device on {port} (firmware {hello.fw_major}.{hello.fw_minor}."
        f"{hello.fw_patch}) speaks serial protocol version {hello.protocol_version}, this host "
        f"speaks version {PROTOCOL_VERSION}: update robotd or reflash the firmware"
    )


def rejected(msg: Error) -> str:
    return (
        f"device rejected {_name(MessageType, msg.rejected_type)} seq {msg.rejected_seq}: "
        f"{_name(ErrorCode, msg.code)}"
    )


def _name(kind: type[ErrorCode] | type[MessageType], value: int) -> str:
    try:
        return kind(value).name
    except ValueError:
        return f"{kind.__name__} {value:#04x}"
