"""Pydantic models of every payload the daemon publishes and logs (its outputs).

The daemon builds these payloads itself (:mod:`robotd.snapshot`, :mod:`robotd.status`,
:mod:`robotd.events`); the models fix their shape and give their JSON Schemas
(:func:`robotd.contract.json_schemas`, ``schemas/``), and the tests validate what the daemon
sends against them. The daemon itself never imports this module: its log carries the schemas
generated from it at build time (:mod:`robotd.logs.schemas`).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

OUTPUT = ConfigDict(extra="forbid", allow_inf_nan=False, defer_build=True)
"""Every output model's config (and how :mod:`robotd.contract` tells an output from an input)."""


class GoalProgress(BaseModel):
    model_config = OUTPUT
    x: float
    y: float
    theta: float | None
    distance: float = Field(description="m to the goal position")
    heading_error: float | None = Field(description="rad to the goal heading, if any")


class Odom(BaseModel):
    """``odom``: pose in the odom frame, body velocity and the command, every tick."""

    model_config = OUTPUT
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
    mode: str = Field(description="stop | link_down | tuning | goal | velocity | idle")
    tick: int
    goal: GoalProgress | None = None


class SimTruth(BaseModel):
    """``sim/truth`` (``--sim`` only): where the simulated robot really is, every tick."""

    model_config = OUTPUT
    stamp: float = Field(description="Unix time, s")
    x: float = Field(description="m, in the odom frame (both start at the origin)")
    y: float
    theta: float = Field(description="rad, wrapped to (-pi, pi]")


class WheelState(BaseModel):
    model_config = OUTPUT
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

    model_config = OUTPUT
    stamp: float
    tick: int
    left: WheelState
    right: WheelState
    tune: dict[str, Any] | None = Field(
        default=None, description="the running tuning experiment (core TuneStatus), if any"
    )


class LatencyStats(BaseModel):
    model_config = OUTPUT
    p50_ms: float
    p99_ms: float
    max_ms: float


class LoopStatus(BaseModel):
    model_config = OUTPUT
    period: float = Field(description="configured period, s")
    ticks: int
    late: int = Field(description="ticks started > 20 % of a period after their deadline")
    missed: int = Field(description="deadlines skipped because the loop was too late")
    lateness: LatencyStats = Field(description="tick start minus its deadline, last window")
    work: LatencyStats = Field(description="time spent in a tick, last window")


class FirmwareReportStatus(BaseModel):
    model_config = OUTPUT
    applying: bool = Field(description="the firmware applies the host's motor commands")
    watchdog_tripped: bool = Field(description="the newest judged sample had WATCHDOG_TRIPPED")
    pwm_mismatch: bool = Field(description="the device applies a PWM other than commanded")
    host_frames_dropped: int = Field(description="Telemetry samples with RX_ERROR, cumulative")
    reboots: int = Field(description="device reboots seen over the link's life")


class LinkStatus(BaseModel):
    model_config = OUTPUT
    state: str = Field(description="up | down | connecting")
    port: str | None
    firmware: str | None = Field(
        description="firmware version of the device's newest Hello, of any protocol version "
        "(see compatible); kept while the link is down: the last one seen")
    protocol: int | None = Field(
        default=None, description="serial protocol version of that Hello (None before any)")
    compatible: bool | None = Field(
        default=None, description="that Hello's protocol version is this host's (false: a "
        "version mismatch, reflash the firmware or update robotd; None before any Hello)")
    batches: bool = Field(
        default=False, description="telemetry comes as one TelemetryBatch per control period"
    )
    telemetry_period_ms: int | None = Field(
        default=None, description="the device's sampling period in force: its Hello's, then "
        "the one its Configure acknowledged (None while the link is not up)")
    watchdog_ms: int | None = Field(
        default=None, description="the device's watchdog in force, as telemetry_period_ms")
    reason: str | None = Field(description="why the link is in this state")
    detail: dict[str, Any] = Field(default_factory=dict, description="link counters")
    firmware_report: FirmwareReportStatus | None = Field(
        default=None, description="what the device's own telemetry says of the host's commands"
    )


class EstopStatus(BaseModel):
    model_config = OUTPUT
    latched: bool
    since: float | None = Field(description="Unix time s the latch was set")
    source: str | None = Field(description="who latched it: zenoh, foxglove, ros2, web, config")
    reason: str | None
    presses: int = Field(description="e-stops received since the start, latched or not: a "
                         "release may name the count it saw")


class Status(BaseModel):
    """``status``: 1 Hz health summary."""

    model_config = OUTPUT
    stamp: float
    name: str
    version: str
    uptime: float
    mode: str
    sim: bool = Field(description="running against the simulated base (--sim)")
    firmware: str | None = Field(description="link.firmware: the device's newest Hello's")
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
    motion_lock: str | None = Field(
        default=None, description="why motion is refused outside the e-stop (no wiring check "
        "passed yet, with safety.require_wiring_check), or None")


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
    "configure_unsupported",  # no CONFIGURE capability: the device runs its own settings
    "device_error",
    "device_rebooted",
    "firmware_not_applying",  # the firmware does not apply the host's motor commands
    "firmware_applying",  # ... and does again
    "twin",  # another daemon under this robot's name appeared (or left)
]


class Event(BaseModel):
    """``events``: something happened that a human or a client should know about."""

    model_config = OUTPUT
    stamp: float
    kind: EventKind
    text: str
    key: str | None = Field(default=None, description="the bus key concerned, if any")
    data: dict[str, Any] | None = None


class ConfigReply(BaseModel):
    """``config`` query reply: the whole live configuration and its revision."""

    model_config = OUTPUT
    revision: int = Field(description="increments on every accepted change")
    config: dict[str, Any]


class SerialTelemetry(BaseModel):
    """One Telemetry or TelemetryBatch frame as received (log only: an item of
    ``/control/input.serial``); its samples' stamps and counts are the tick's ``telemetry``
    and ``earlier``, written once."""

    model_config = OUTPUT
    seq: int
    received: float = Field(description="host monotonic s at arrival")
    samples: int = Field(default=1, ge=1, description="samples in the frame (a batch: 2..8)")
    flags: int
    last_motor_seq: int
    pwm_left: int
    pwm_right: int


class SerialMotor(BaseModel):
    """``/serial/motor`` (log only): one MotorCommand as sent."""

    model_config = OUTPUT
    seq: int | None = Field(description="frame seq; None if the link was down (not sent)")
    left: int
    right: int
    why: str | None = None


class StopRecord(BaseModel):
    """``/stop`` (log only): a tick's first stop arrived (the others of that tick are merged
    into it); its payload is not parsed."""

    model_config = OUTPUT
    size: int
