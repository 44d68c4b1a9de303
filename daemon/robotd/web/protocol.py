"""The console's WebSocket messages (pure: text in, values out, no clock of its own).

Page -> daemon: one JSON object per text frame, at most :data:`MAX_MESSAGE_BYTES`, its
``type`` one of ``hello`` (first, with the token), ``cmd_vel``, ``goal``, ``stop``, ``estop``,
``release``. Strict: unknown types or keys, wrong JSON types, NaN and infinities are refused
with a :class:`WireError` naming what was wrong.

Daemon -> page: ``welcome`` (after a good hello), ``tick`` (every control tick), ``status``
(the 1 Hz status payload as is), ``event``, ``verdict`` (a refused or newly accepted command),
``error`` (a refused message). Close codes: :data:`CLOSE_TOKEN` for a wrong or missing token,
1008 for a flood or a missing hello, 1009 (by the WebSocket library) for an oversized message,
1013 when too many pages are open.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from robotd.messages import encode_json

MAX_MESSAGE_BYTES = 4096
"""Larger frames close the socket (code 1009): no message of the page comes near this."""
FLOOD_MESSAGES_PER_SECOND = 100
"""A page sending more than this in any 1 s is disconnected: the joystick sends 10 a second.
Dropping alone is not enough: decoding a flood costs the loop time whatever is done with it."""
HELLO_TIMEOUT = 5.0
"""s a new socket has to send its hello."""
CLOSE_TOKEN = 4401
CLOSE_POLICY = 1008
CLOSE_BUSY = 1013

_WIRE = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Hello(BaseModel):
    model_config = _WIRE
    type: Literal["hello"]
    token: str | None = Field(default=None, max_length=256)


class CmdVel(BaseModel):
    model_config = _WIRE
    type: Literal["cmd_vel"]
    linear: float
    angular: float


class Goal(BaseModel):
    model_config = _WIRE
    type: Literal["goal"]
    x: float
    y: float
    theta: float | None = None


class Stop(BaseModel):
    model_config = _WIRE
    type: Literal["stop"]
    owed: bool = False
    """The stop a hidden page owes for what it set going: applied by the rule of a page that
    went away (``commands.owes_stop``), so not after anyone else commanded the robot since."""


class Estop(BaseModel):
    model_config = _WIRE
    type: Literal["estop"]
    reason: str | None = Field(default=None, max_length=200)


class Release(BaseModel):
    model_config = _WIRE
    type: Literal["release"]
    reason: str | None = Field(default=None, max_length=200)
    presses: int | None = Field(default=None, ge=0, le=2**53)
    """The e-stop presses the page saw (status.estop.presses): refused if pressed since."""


ClientMessage = Hello | CmdVel | Goal | Stop | Estop | Release
_ADAPTER: TypeAdapter[ClientMessage] = TypeAdapter(
    Annotated[ClientMessage, Field(discriminator="type")]
)
_TYPES = ("hello", "cmd_vel", "goal", "stop", "estop", "release")


class WireError(Exception):
    """A message refused; the text says what was wrong, for the page and the daemon's events."""


def parse_message(raw: str | bytes) -> ClientMessage:
    if isinstance(raw, bytes):
        raise WireError("binary frames are not accepted: send JSON text")
    if len(raw.encode()) > MAX_MESSAGE_BYTES:  # the library enforces this; a check costs nothing
        raise WireError(f"message larger than {MAX_MESSAGE_BYTES} bytes")
    try:
        data = json.loads(raw, parse_constant=_no_constant, object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise WireError(f"key {_printable(str(exc))} given twice") from None
    except ValueError as exc:
        raise WireError(f"not JSON: {exc}") from None
    except RecursionError:  # "[[[[..." a few thousand deep: json's C decoder gives up
        raise WireError("JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise WireError(f"expected a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in _TYPES:
        raise WireError(f"type: expected one of {', '.join(_TYPES)}, got {kind!r}")
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        raise WireError(_describe(exc)) from None


def stop_intended(raw: str | bytes) -> Literal["estop", "stop"] | None:
    """For a message refused: was it an e-stop or a stop? Those act whatever else is wrong
    with them (a long reason, an extra key), as on the bus: a page or a bumper script whose
    E-STOP carries one field too many must not find the robot still moving."""
    if isinstance(raw, bytes):
        return None
    kinds: list[object] = []

    def collect(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        kinds.extend(value for key, value in pairs if key == "type")
        return dict(pairs)

    try:
        data = json.loads(raw, object_pairs_hook=collect)
    except (ValueError, RecursionError):
        return None
    if not isinstance(data, dict):
        return None
    if "estop" in kinds:  # any type of the top object, a key given twice included
        return "estop"
    return "stop" if "stop" in kinds else None


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are each given once: a key twice is refused (json takes the
    last one, where a proxy or a log reader may take the first: a stop read as a cmd_vel)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


def _printable(text: str, limit: int = 40) -> str:
    """A page's text as it may go into the log and the events: one line, bounded (a key
    holding a newline had forged a log line)."""
    return text if len(text) <= limit and text.isprintable() else repr(text[:limit])


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        loc = _printable(".".join(str(p) for p in err["loc"][1:])) or "(message)"
        if err["type"] == "extra_forbidden":
            parts.append(f"{loc}: unknown key")
        else:
            parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)


FLOOD_BYTES_PER_SECOND = 32 * 1024
"""Bytes a socket may send in any second, frames of every kind: a page sends under 1 KiB/s
(a 10 Hz cmd_vel is ~0.8 KiB/s), and the message gate's 100 cmd_vels a second ~8 KiB/s."""


class ByteGate:
    """More than ``limit`` bytes within about ``window`` seconds trips it (for good).

    A sliding window, estimated from two fixed ones: the previous window's bytes count in
    proportion to its part still inside the last ``window`` seconds. Fixed windows alone let
    twice the budget through across a boundary (32 KiB at 0.99 s, 32 KiB more at 1.00 s)."""

    def __init__(self, limit: int = FLOOD_BYTES_PER_SECOND, window: float = 1.0) -> None:
        self.limit = limit
        self.window = window
        self.tripped = False
        self._start: float | None = None  # of the current fixed window
        self._bytes = 0
        self._previous = 0  # the bytes of the window before it

    def admit(self, size: int, now: float) -> bool:
        """Count `size` bytes at ``now``; False once the budget is exceeded."""
        if self._start is None:
            self._start = now
        windows = math.floor((now - self._start) / self.window)
        if windows >= 1:
            self._previous = self._bytes if windows == 1 else 0
            self._start += windows * self.window
            self._bytes = 0
        self._bytes += size
        inside = max(0.0, 1.0 - (now - self._start) / self.window)
        self.tripped = self.tripped or self._previous * inside + self._bytes > self.limit
        return not self.tripped


MAX_CONNECTIONS_PER_PEER = 16
"""TCP connections one address may hold open at once, handshakes and file GETs included: a
page holds one socket and fetches its files once."""
MAX_CONNECTIONS = 64
"""TCP connections in all: sockets that never finish their upgrade (a slow partial GET
needs no token) had held file descriptors until the daemon could open no more."""


class ConnectionCap:
    """Counts open connections per peer address and in all; refuses past either bound."""

    def __init__(self, per_peer: int = MAX_CONNECTIONS_PER_PEER,
                 total: int = MAX_CONNECTIONS) -> None:
        self.per_peer = per_peer
        self.total = total
        self.open: dict[str, int] = {}

    def admit(self, peer: str) -> str | None:
        """Count a new connection of `peer`; the reason it is refused (not counted), or None."""
        if sum(self.open.values()) >= self.total:
            return f"more than {self.total} connections open: {peer}'s refused"
        if self.open.get(peer, 0) >= self.per_peer:
            return f"more than {self.per_peer} connections open from {peer}: refused"
        self.open[peer] = self.open.get(peer, 0) + 1
        return None

    def closed(self, peer: str) -> None:
        """A connection :meth:`admit` counted has closed."""
        left = self.open[peer] - 1
        if left:
            self.open[peer] = left
        else:
            del self.open[peer]


class FloodGate:
    """More than ``limit`` messages within any ``window`` seconds trips it (for good)."""

    def __init__(self, limit: int = FLOOD_MESSAGES_PER_SECOND, window: float = 1.0) -> None:
        self.limit = limit
        self.window = window
        self._times: deque[float] = deque(maxlen=limit + 1)

    def admit(self, now: float) -> bool:
        """Count one message at ``now``; False once the rate is exceeded."""
        self._times.append(now)
        return not (len(self._times) > self.limit and now - self._times[0] < self.window)


# ---------------------------------------------------------------- daemon -> page


def encode(message: Mapping[str, Any]) -> str:
    return encode_json(message)


def tick_message(odom: Mapping[str, Any], wheels: Mapping[str, Any], estop: Any) -> str:
    """What a page draws each tick: pose, mode, goal, wheel targets vs measured, the latch."""
    return encode({
        "type": "tick",
        "stamp": odom["stamp"],
        "tick": odom["tick"],
        "x": odom["x"], "y": odom["y"], "theta": odom["theta"],
        "v": odom["v"], "w": odom["w"],
        "mode": odom["mode"],
        "goal": odom["goal"],
        "left": {"target": wheels["left"]["target"], "measured": wheels["left"]["measured"]},
        "right": {"target": wheels["right"]["target"], "measured": wheels["right"]["measured"]},
        "estop": {"latched": bool(estop.latched), "source": estop.source,
                  "reason": estop.reason, "since": estop.since, "presses": estop.presses},
    })


def limits_message(max_linear: float | None, max_angular: float | None) -> str:
    """The joystick's full scale after a live change of the velocity limits."""
    return encode({"type": "limits", "max_linear": max_linear, "max_angular": max_angular})


def welcome_message(name: str, config: Mapping[str, Any], token_required: bool) -> str:
    """Sizes and speed limits the page needs (robot drawn to size, joystick full scale)."""
    controller = config["controller"]
    limits = controller["limits"]
    return encode({
        "type": "welcome",
        "name": name,
        "geometry": {"track": controller["geometry"]["track"],
                     "radius": controller["geometry"]["radius"]},
        "max_linear": limits["linear"]["max_velocity"],
        "max_angular": limits["angular"]["max_velocity"],
        "period": controller["period"],
        "token_required": token_required,
        "max_message": MAX_MESSAGE_BYTES,
        "max_rate": FLOOD_MESSAGES_PER_SECOND,
    })
