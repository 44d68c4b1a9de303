"""Settings sections of the second wave (safety and the optional front-ends).

Declared and validated as every other section of :mod:`robotd.config` (strict, physical ranges,
the error names the field); kept here so that ``config.py`` stays one readable page.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    Secret,
    StringConstraints,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from robotd.listen import is_loopback, parse_listen

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

Priority = int


class SafetySettings(BaseModel):
    """The e-stop latch and the command sources' priorities (as ROS ``twist_mux``).

    A cmd_vel stream of a higher-priority source holds control until its deadman expires
    (``controller.cmd_timeout``, one for every source: the controller's own deadman); lower-
    priority cmd_vel and goals are refused meanwhile with an event. Only a cmd_vel stream
    holds control: a goal or a tuning experiment running holds none, and any source's cmd_vel
    (a zero one too) or goal ends it. Defaults: a person's hands on the robot (the web console's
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


class FoxgloveSettings(BaseModel):
    """The live Foxglove WebSocket server (``--foxglove``); off unless asked for."""

    model_config = STRICT
    enabled: bool = False
    listen: str = Field(default="127.0.0.1:8765", description="[HOST:]PORT; port 0: any free")
    allow_remote: bool = Field(
        default=False, description="bind beyond loopback (the protocol has no authentication)"
    )
    allow_control: bool = Field(
        default=False, description="clients may also drive, latch, release and set parameters "
        "(no authentication, no Origin check: any web page reaching the server could too)",
    )
    body_length: float = Field(default=0.20, gt=0.0, le=5.0, description="drawn body, m")
    trail: int = Field(default=200, ge=0, le=5000, description="poses kept in the 3D trail")
    backlog: int = Field(
        default=1024, ge=16, le=65536, description="messages queued per client before drops"
    )

    @field_validator("listen")
    @classmethod
    def _listen(cls, value: str) -> str:
        address = parse_listen(value, any_port=True)
        host = f"[{address.host}]" if ":" in address.host else address.host
        return f"{host}:{address.port}"

    @model_validator(mode="after")
    def _remote(self) -> FoxgloveSettings:
        if not is_loopback(self.host) and not self.allow_remote:
            raise ValueError(
                f"listen {self.listen} is beyond loopback: set allow_remote = true to bind it "
                "(the Foxglove protocol has no authentication; an SSH tunnel is safer)"
            )
        return self

    @property
    def host(self) -> str:
        return parse_listen(self.listen, any_port=True).host

    @property
    def port(self) -> int:
        return parse_listen(self.listen, any_port=True).port


WebToken = Secret[Annotated[str, StringConstraints(min_length=16, max_length=256,
                                                   pattern=r"^[\x21-\x7e]+$")]]
"""The web console's token: 16-256 printable ASCII characters, kept out of every dump."""

TOKEN_MASK = str(Secret("token"))
"""What every dump shows in place of a set token ("**********")."""


class WebSettings(BaseModel):
    """The web console (``--web [HOST:]PORT``): a page to drive and watch the robot."""

    model_config = STRICT
    enabled: bool = False
    listen: str = Field(default="127.0.0.1:8080", description="[HOST:]PORT of page + socket")
    # A Secret: whatever dumps the settings (the `config` query, the log's /config record,
    # --print-config) shows "**********", never the token itself.
    token: WebToken | None = Field(
        default=None,
        description="required of every page; unset beyond loopback: one is generated per run",
    )
    max_pages: int = Field(default=8, ge=1, le=64,
                           description="pages open at once (with the token)")

    @field_validator("listen")
    @classmethod
    def _listen(cls, value: str) -> str:
        parse_listen(value)
        return value

    @field_validator("token", mode="before")
    @classmethod
    def _not_the_mask(cls, value: object) -> object:
        # `robotd --print-config > robotd.toml` writes the mask: say so, not "too short"
        if value == TOKEN_MASK:
            raise PydanticCustomError(
                "masked_token", "this is the mask a dump of the settings shows in place of "
                "the token (robotd --print-config), not a token: put the real one here, or "
                "leave web.token out (none is needed on loopback; beyond it one is generated "
                "per run)")
        return value
