"""The simulated base of ``robotd --sim`` from the ``[simulation]`` settings and the geometry.

The controller's geometry is what the robot is believed to be; ``[simulation]`` may make the
true robot differ from it (wheel radii, track, motor gains, wiring faults).
"""

from __future__ import annotations

from dataclasses import replace

from robotd.core.params import Geometry
from robotd.link_sections import SimSettings

from .plant import EncoderParams, MotorParams, PlantParams
from .wiring import Wiring


def sim_plant(s: SimSettings, g: Geometry) -> PlantParams:
    motor = MotorParams()
    return PlantParams(
        left=replace(motor, gain=motor.gain * s.motor_gain_left),
        right=replace(motor, gain=motor.gain * s.motor_gain_right),
        encoder=EncoderParams(
            counts_per_rev=round(g.counts_per_rev_left), noise_std=s.encoder_noise, seed=s.seed
        ),
        radius=g.radius,
        track=g.track if s.track is None else s.track,
        radius_left=s.radius_left,
        radius_right=s.radius_right,
    )


def sim_wiring(s: SimSettings) -> Wiring:
    return Wiring(**{name: getattr(s, name) for name in Wiring._fields})
