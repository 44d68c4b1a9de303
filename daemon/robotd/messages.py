"""Pydantic models of every input payload, and how an input is parsed.

Inputs (what the daemon is told) are strict: unknown keys, wrong types, missing fields, NaN and
infinities are rejected, and so is anything larger than :data:`MAX_PAYLOAD_BYTES` before it is
parsed. :func:`parse_input` turns all of that into a :class:`PayloadError` whose text names the
field and the reason; the daemon puts that text on ``events`` and counts it in ``status``.

The outputs' models are in :mod:`robotd.output_messages`; with these they are the one source of
``schemas/`` (:mod:`robotd.contract`).
"""

from __future__ import annotations

import json
from typing import Any, Literal, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from robotd.contract import MAX_TUNE_DURATION, MAX_TUNE_HYSTERESIS, MAX_TUNE_TARGET
from robotd.core.params import MAX_ANGULAR, MAX_LINEAR, MAX_PWM
from robotd.core.tick_io import Tune

MAX_GOAL_DISTANCE = 1000.0
"""m: goal coordinates beyond this are refused (a typo, or an overflow waiting to happen)."""

MAX_PAYLOAD_BYTES = 64 * 1024
"""Inputs larger than this are rejected unread (a bus is not a way to exhaust the daemon)."""

_INPUT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, frozen=True, defer_build=True)

Finite = float  # with allow_inf_nan=False on every model, a float field is finite

encode_json = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
"""A payload as compact JSON, NaN and infinities refused (ValueError): what the bus, the log,
the web page and the ROS 2 log profile write. One encoder for all of them: ``json.dumps`` with
options builds a new encoder per call, and payloads go out every tick."""


# ---------------------------------------------------------------- inputs


class CmdVel(BaseModel):
    """``cmd_vel``: desired body velocity (REP-103: x forward, w counter-clockwise)."""

    model_config = _INPUT
    linear: Finite = Field(ge=-MAX_LINEAR, le=MAX_LINEAR,
                           description="linear velocity v, m/s (positive forward)")
    angular: Finite = Field(ge=-MAX_ANGULAR, le=MAX_ANGULAR,
                            description="angular velocity w, rad/s (positive counter-clockwise)")


class Goal(BaseModel):
    """``goal``: a pose to reach in the odom frame; without theta the heading is free."""

    model_config = _INPUT
    x: Finite = Field(ge=-MAX_GOAL_DISTANCE, le=MAX_GOAL_DISTANCE, description="m, odom frame")
    y: Finite = Field(ge=-MAX_GOAL_DISTANCE, le=MAX_GOAL_DISTANCE, description="m, odom frame")
    theta: Finite | None = Field(default=None, ge=-4.0, le=4.0,
                                 description="rad, within +-4 (a little beyond pi); omitted: "
                                 "any final heading")


class ConfigChange(BaseModel):
    """``config`` query payload: a partial update of the live tunables, applied atomically.

    ``controller`` is a nested partial object of the controller parameters (e.g.
    ``{"controller": {"pid_left": {"kp": 40}}}``); only the sections listed in
    :data:`robotd.config.TUNABLE_SECTIONS` may change at run time.
    """

    model_config = _INPUT
    controller: dict[str, Any] = Field(default_factory=dict)


class EstopRequest(BaseModel):
    """``estop`` and ``release``: any payload latches (or releases); a JSON object may say why.

    An e-stop is never refused for its payload: one that does not parse latches all the same,
    without a reason."""

    model_config = _INPUT
    reason: str | None = Field(default=None, max_length=200, description="why, for the log")
    presses: int | None = Field(
        default=None, ge=0, le=2**53,
        description="release: the e-stop presses its sender saw (status.estop.presses); "
        "refused if the e-stop was pressed again since")


# ---------------------------------------------------------------- parsing

_M = TypeVar("_M", bound=BaseModel)


class PayloadError(ValueError):
    """An input payload was rejected; ``str()`` names the field and what is wrong."""


MAX_KEY_CHARS = 64
"""A key from outside, as an error quotes it: an unknown key of 5000 characters had been
echoed whole into the reply, the event and the log."""


def describe(exc: ValidationError, root: str = "") -> str:
    """``root.field.path: message; ...`` for a validation error (short, one line); an error of
    the whole object reads ``root: message``."""
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(quote_key(str(p)) for p in (root, *err["loc"]) if p)
        unknown = err["type"] in ("extra_forbidden", "unexpected_keyword_argument")
        # pydantic prefixes a validator's own text with "Value error, "
        msg = "unknown key" if unknown else err["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def quote_key(part: str) -> str:
    return part if len(part) <= MAX_KEY_CHARS else part[:MAX_KEY_CHARS - 3] + "..."


def parse_input(model: type[_M], raw: bytes) -> _M:
    """Validate one input payload (JSON bytes) or raise :class:`PayloadError`."""
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload too large: {len(raw)} bytes > {MAX_PAYLOAD_BYTES}")
    if not raw.strip():
        raise PayloadError("empty payload: expected a JSON object")
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise PayloadError(describe(exc)) from None


# ---------------------------------------------------------------- tune (input)



def _bad(message: str) -> PydanticCustomError:
    # a custom error keeps the message as written (no "Value error, " prefix)
    return PydanticCustomError("tune_request", message)


class TuneRequest(BaseModel):
    """``tune``: run a tuning experiment (the robot pivots on the held wheel)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, frozen=True)

    wheel: Literal["left", "right"]
    experiment: Literal["step", "relay", "ultimate", "spin"] = Field(
        description="step: speed step under the wheel's PID; relay: relay feedback around "
        "target; ultimate: P-only control with gain kp (the course's experiment); spin: "
        "open-loop PWM amplitude in the sign of target, aborted beyond |target| (wiring check)"
    )
    target: float = Field(ge=-MAX_TUNE_TARGET, le=MAX_TUNE_TARGET,
                          description="wheel speed, rad/s, non-zero")
    amplitude: float = Field(
        gt=0, le=MAX_PWM, description="PWM: relay swing around its bias; |PWM| cap otherwise"
    )
    duration: float = Field(gt=0, le=MAX_TUNE_DURATION,
                            description="s; the experiment then ends")
    kp: float | None = Field(default=None, gt=0, le=1e4, description="ultimate: the P gain")
    hysteresis: float = Field(default=0.0, ge=0, le=MAX_TUNE_HYSTERESIS,
                              description="relay band, rad/s")
    bias: float | None = Field(
        default=None, ge=-MAX_PWM, le=MAX_PWM, description="relay centre PWM (default: feedforward)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.target == 0.0:
            raise _bad("target: must be a non-zero wheel speed")
        if self.experiment == "ultimate" and self.kp is None:
            raise _bad("kp: required for the ultimate experiment")
        if self.experiment != "ultimate" and self.kp is not None:
            raise _bad(f"kp: only for the ultimate experiment, not {self.experiment}")
        if self.experiment != "relay" and (self.bias is not None or self.hysteresis != 0.0):
            raise _bad(f"bias, hysteresis: only for the relay experiment ({self.experiment})")
        return self

    def command(self, now: float) -> Tune:
        return Tune(
            wheel=self.wheel,
            experiment=self.experiment,
            target=self.target,
            amplitude=self.amplitude,
            duration=self.duration,
            t=now,
            kp=self.kp,
            hysteresis=self.hysteresis,
            bias=self.bias,
        )


def tune_command_from_payload(raw: bytes, now: float) -> Tune:
    """The controller command for a ``tune`` payload received at host time ``now``.

    Raises :class:`robotd.messages.PayloadError` (a ValueError) naming the field.
    """
    return parse_input(TuneRequest, raw).command(now)

