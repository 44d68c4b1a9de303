"""Settings sections of the second wave (safety and the optional front-ends).

Declared and validated as every other section of :mod:`robotd.config` (strict, physical ranges,
the error names the field); kept here so that ``config.py`` stays one readable page.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

Priority = int


class SafetySettings(BaseModel):
    """The e-stop latch and the command sources' priorities (as ROS ``twist_mux``).

    A cmd_vel stream of a higher-priority source holds control until its own deadman expires
    (``timeouts``, default ``controller.cmd_timeout``); lower-priority cmd_vel and goals are
    refused meanwhile with an event. Defaults: a person's hands on the robot (the web console's
    joystick, Foxglove's teleop panel) beat scripts and robotctl on the bus, which beat ROS 2
    navigation."""

    model_config = STRICT
    start_latched: bool = Field(
        default=False, description="start with the e-stop latched: nothing moves until release"
    )
    priority_web: Priority = Field(default=30, ge=0, le=100)
    priority_foxglove: Priority = Field(default=30, ge=0, le=100)
    priority_zenoh: Priority = Field(default=20, ge=0, le=100)
    priority_ros2: Priority = Field(default=10, ge=0, le=100)
    max_commands_per_tick: int = Field(
        default=256, ge=1, le=10000, description="motion commands per tick beyond which the "
        "rest are dropped and counted"
    )
    require_wiring_check: bool = Field(
        default=False, description="refuse motion until a robotctl check passed on this port"
    )

    def priorities(self) -> dict[str, int]:
        return {"web": self.priority_web, "foxglove": self.priority_foxglove,
                "zenoh": self.priority_zenoh, "ros2": self.priority_ros2}
