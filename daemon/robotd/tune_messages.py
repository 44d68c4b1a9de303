"""The ``robot/<name>/tune`` bus input: one tuning experiment on one wheel.

Payload (JSON object; SI units, PWM in driver units)::

    {"wheel": "left", "experiment": "relay", "target": 8.0, "amplitude": 60, "duration": 6.0}

plus ``kp`` (required for ``ultimate``), ``hysteresis`` (relay, rad/s) and ``bias`` (relay,
PWM; default: the wheel's feedforward at ``target``). Validated like every input of
:mod:`robotd.messages`: unknown keys, wrong types, NaN/inf and out-of-range values are refused
with the field named. The controller checks what depends on the live parameters (pwm_max,
max_wheel_speed) and answers with a ``rejected`` event.
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from robotd.core.controller import Tune
from robotd.messages import PayloadError, parse_input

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
    try:
        return parse_input(TuneRequest, raw).command(now)
    except PayloadError:
        raise
    except ValueError as exc:  # defensive: anything else pydantic lets through
        raise PayloadError(str(exc)) from None
