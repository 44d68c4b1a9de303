"""Simulated robot base: a motor + encoder plant behind the firmware's protocol, on a pty.

- `plant`: pure motor/encoder/pose model (state in, state out, time as a parameter);
- `device`: the firmware's behaviour, sans-I/O (host bytes + time in, bytes out);
- `pty_base`: the I/O shell (`SimBase`), real time on a thread or stepped by `advance(dt)`.
"""

from .device import DeviceCounters, GroundTruth, SimDevice
from .faults import ByteFaults
from .plant import EncoderParams, MotorParams, PlantInput, PlantParams, PlantState, Pose
from .pty_base import SimBase
from .wiring import Wiring

__all__ = [
    "ByteFaults",
    "DeviceCounters",
    "EncoderParams",
    "GroundTruth",
    "MotorParams",
    "PlantInput",
    "PlantParams",
    "PlantState",
    "Pose",
    "SimBase",
    "SimDevice",
    "Wiring",
]
