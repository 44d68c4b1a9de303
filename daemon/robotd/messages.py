"""Pydantic models of every bus and log payload: the one source of ``schemas/``.

Inputs (what the daemon is told) are strict: unknown keys, wrong types, missing fields, NaN and
infinities are rejected, and so is anything larger than :data:`MAX_PAYLOAD_BYTES` before it is
parsed. :func:`parse_input` turns all of that into a :class:`PayloadError` whose text names the
field and the reason; the daemon puts that text on ``events`` and counts it in ``status``.

Outputs (what the daemon publishes and logs) are built by the daemon itself; the models fix
their shape and give the JSON Schemas (:func:`json_schemas`).
"""

from __future__ import annotations

import json
from typing import Any, Literal, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from robotd.core.params import MAX_ANGULAR, MAX_LINEAR
from robotd.core.tick_io import Tune

MAX_GOAL_DISTANCE = 1000.0
"""m: goal coordinates beyond this are refused (a typo, or an overflow waiting to happen)."""

MAX_PAYLOAD_BYTES = 64 * 1024
"""Inputs larger than this are rejected unread (a bus is not a way to exhaust the daemon)."""

_INPUT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, frozen=True, defer_build=True)
_OUTPUT = ConfigDict(extra="forbid", allow_inf_nan=False, defer_build=True)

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


# ---------------------------------------------------------------- outputs


class GoalProgress(BaseModel):
    model_config = _OUTPUT
    x: float
    y: float
    theta: float | None
    distance: float = Field(description="m to the goal position")
    heading_error: float | None = Field(description="rad to the goal heading, if any")


class Odom(BaseModel):
    """``odom``: pose in the odom frame, body velocity and the command, every tick."""

    model_config = _OUTPUT
    stamp: float = Field(description="Unix time, s")
    frame_id: Literal["odom"] = "odom"
    child_frame_id: Literal["base_link"] = "base_link"
    x: float
    y: float
    theta: float = Field(description="rad, wrapped to (-pi, pi]")
    v: float = Field(description="measured linear velocity, m/s")
    w: float = Field(description="measured angular velocity, rad/s")
    cmd_v: float = Field(description="v requested by the active mode, before limits, m/s")
    cmd_w: float = Field(description="w requested by the active mode, before limits, rad/s")
    limited_v: float = Field(description="v after the limiter: what the wheels are asked for")
    limited_w: float = Field(description="w after the limiter, rad/s")
    mode: str = Field(description="stop | link_down | goal | velocity | idle")
    tick: int
    goal: GoalProgress | None = None


class SimTruth(BaseModel):
    """``sim/truth`` (``--sim`` only): where the simulated robot really is, every tick."""

    model_config = _OUTPUT
    stamp: float = Field(description="Unix time, s")
    x: float = Field(description="m, in the odom frame (both start at the origin)")
    y: float
    theta: float = Field(description="rad, wrapped to (-pi, pi]")


class WheelState(BaseModel):
    model_config = _OUTPUT
    counts: int = Field(description="cumulative encoder counts (sign: forward positive)")
    target: float = Field(description="target wheel speed, rad/s")
    measured: float = Field(description="measured wheel speed, rad/s (from MCU timestamps)")
    p: float
    i: float
    d: float
    ff: float
    pwm: int = Field(description="PWM commanded, -pwm_max..pwm_max")


class Wheels(BaseModel):
    """``wheels``: per-wheel state, every tick."""

    model_config = _OUTPUT
    stamp: float
    tick: int
    left: WheelState
    right: WheelState
    tune: dict[str, Any] | None = Field(
        default=None, description="the running tuning experiment (core TuneStatus), if any"
    )


class LatencyStats(BaseModel):
    model_config = _OUTPUT
    p50_ms: float
    p99_ms: float
    max_ms: float


class LoopStatus(BaseModel):
    model_config = _OUTPUT
    period: float = Field(description="configured period, s")
    ticks: int
    late: int = Field(description="ticks started > 20 % of a period after their deadline")
    missed: int = Field(description="deadlines skipped because the loop was too late")
    lateness: LatencyStats = Field(description="tick start minus its deadline, last window")
    work: LatencyStats = Field(description="time spent in a tick, last window")


class FirmwareReportStatus(BaseModel):
    model_config = _OUTPUT
    applying: bool = Field(description="the firmware applies the host's motor commands")
    watchdog_tripped: bool = Field(description="the newest judged sample had WATCHDOG_TRIPPED")
    pwm_mismatch: bool = Field(description="the device applies a PWM other than commanded")
    host_frames_dropped: int = Field(description="Telemetry samples with RX_ERROR, cumulative")
    reboots: int = Field(description="device reboots seen over the link's life")


class LinkStatus(BaseModel):
    model_config = _OUTPUT
    state: str = Field(description="up | down | connecting")
    port: str | None
    firmware: str | None = Field(description="firmware version from the Hello handshake")
    batches: bool = Field(
        default=False, description="telemetry comes as one TelemetryBatch per control period"
    )
    reason: str | None = Field(description="why the link is in this state")
    detail: dict[str, Any] = Field(default_factory=dict, description="link counters")
    firmware_report: FirmwareReportStatus | None = Field(
        default=None, description="what the device's own telemetry says of the host's commands"
    )


class EstopStatus(BaseModel):
    model_config = _OUTPUT
    latched: bool
    since: float | None = Field(description="Unix time s the latch was set")
    source: str | None = Field(description="who latched it: zenoh, foxglove, ros2, web, config")
    reason: str | None


class Status(BaseModel):
    """``status``: 1 Hz health summary."""

    model_config = _OUTPUT
    stamp: float
    name: str
    version: str
    uptime: float
    mode: str
    sim: bool = Field(description="running against the simulated base (--sim)")
    firmware: str | None
    link: LinkStatus
    loop: LoopStatus
    errors: dict[str, Any] = Field(
        description="rejected inputs per key, controller faults, bus errors"
    )
    log: dict[str, Any] = Field(description="logger status (LOGSINK_API)")
    goal: GoalProgress | None = None
    config_revision: int
    estop: EstopStatus
    twins: list[str] = Field(description="zids of other daemons seen under this name")


EventKind = Literal[
    "started",  # daemon up
    "stopping",  # daemon exiting, motors zeroed
    "rejected",  # an input was refused: key and reason
    "limited",  # a cmd_vel beyond the velocity limits (it is limited, not refused)
    "goal_accepted",
    "goal_reached",
    "goal_aborted",
    "stop",
    "cmd_timeout",  # the cmd_vel deadman expired
    "link",  # the serial link's own state change and reason
    "tune_started",  # a tuning experiment began (mode "tuning")
    "tune_done",
    "tune_aborted",
    "link_up",  # the controller sees fresh telemetry again
    "link_down",  # the controller lost the link or telemetry went stale
    "config_changed",
    "config_applied",
    "config_rejected",
    "log_off",
    "log_on",  # logging works again after log_off (a new file)
    "log_salvaged",
    "log_salvage_failed",
    "log_deleted",  # the disk budget deleted the oldest finished log (file, bytes)
    "estop",  # the e-stop latched (source, reason)
    "wiring_checked",  # safety.require_wiring_check: a check passed, motion allowed
    "release",  # the e-stop released; the robot waits for a new command
    "fault",  # a wheel's PID step overflowed: that wheel zeroed, its PID reset
    "odometry_rebaselined",  # the device rebooted: counts restarted, pose kept
    # the serial link's own reports
    "version_mismatch",
    "handshake_timeout",
    "configure_rejected",
    "device_error",
    "device_rebooted",
    "firmware_not_applying",  # the firmware does not apply the host's motor commands
    "firmware_applying",  # ... and does again
    "twin",  # another daemon under this robot's name appeared (or left)
]


class Event(BaseModel):
    """``events``: something happened that a human or a client should know about."""

    model_config = _OUTPUT
    stamp: float
    kind: EventKind
    text: str
    key: str | None = Field(default=None, description="the bus key concerned, if any")
    data: dict[str, Any] | None = None


class ConfigReply(BaseModel):
    """``config`` query reply: the whole live configuration and its revision."""

    model_config = _OUTPUT
    revision: int = Field(description="increments on every accepted change")
    config: dict[str, Any]


class SerialTelemetry(BaseModel):
    """One Telemetry or TelemetryBatch frame as received (log only: an item of
    ``/control/input.serial``); its samples' stamps and counts are the tick's ``telemetry``
    and ``earlier``, written once."""

    model_config = _OUTPUT
    seq: int
    received: float = Field(description="host monotonic s at arrival")
    samples: int = Field(default=1, ge=1, description="samples in the frame (a batch: 2..8)")
    flags: int
    last_motor_seq: int
    pwm_left: int
    pwm_right: int


class SerialMotor(BaseModel):
    """``/serial/motor`` (log only): one MotorCommand as sent."""

    model_config = _OUTPUT
    seq: int | None = Field(description="frame seq; None if the link was down (not sent)")
    left: int
    right: int
    why: str | None = None


class StopRecord(BaseModel):
    """``/stop`` (log only): a stop arrived; its payload is not parsed."""

    model_config = _OUTPUT
    size: int


# ---------------------------------------------------------------- parsing

_M = TypeVar("_M", bound=BaseModel)


class PayloadError(ValueError):
    """An input payload was rejected; ``str()`` names the field and what is wrong."""


def describe(exc: ValidationError) -> str:
    """``field.path: message; ...`` for a validation error (short, one line)."""
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in err["loc"])
        unknown = err["type"] in ("extra_forbidden", "unexpected_keyword_argument")
        msg = "unknown key" if unknown else err["msg"]
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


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

MAX_TARGET = 100.0
"""rad/s: far beyond any wheel of this class (~21 rad/s at full PWM): a typo guard."""
MAX_DURATION = 60.0
MAX_PWM = 255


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
    target: float = Field(ge=-MAX_TARGET, le=MAX_TARGET, description="wheel speed, rad/s, non-zero")
    amplitude: float = Field(
        gt=0, le=MAX_PWM, description="PWM: relay swing around its bias; |PWM| cap otherwise"
    )
    duration: float = Field(gt=0, le=MAX_DURATION, description="s; the experiment then ends")
    kp: float | None = Field(default=None, gt=0, le=1e4, description="ultimate: the P gain")
    hysteresis: float = Field(default=0.0, ge=0, le=10.0, description="relay band, rad/s")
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


def output_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The JSON Schema of a payload model (outputs as serialized, inputs as validated)."""
    mode = "serialization" if model.model_config is _OUTPUT else "validation"
    return model.model_json_schema(mode=mode)
