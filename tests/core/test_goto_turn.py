"""The final turn on the spot, in simulated time on the plant model: where the robot comes to
rest after ``goal_reached``, not where it was when the goal was reached.

The robot reaches the heading tolerance still turning (it lags its command) and its wheels
coast on once the goal is reached (PWM 0): a braking profile aimed at the heading itself left
it 0.02-0.045 rad past the goal on the default base, and past the 0.05 rad tolerance with
0.1 s motors (review sim2, item 7: 3 of 5 turns on the default sim ended outside it).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from robotd.core import controller as core
from robotd.core.params import ControllerParams
from robotd.sim import plant

PERIOD = 0.1
SAMPLES = 5  # a 20 ms TelemetryBatch per 100 ms tick, every sample to the controller
TURNS = (0.3, 0.8, 1.57, 2.5, 3.0, -0.3, -1.57, -3.0)


def _plant(params: ControllerParams, time_constant: float | None = None) -> plant.PlantParams:
    g = params.geometry
    base = plant.PlantParams(
        encoder=plant.EncoderParams(counts_per_rev=round(g.counts_per_rev_left)),
        radius=g.radius, track=g.track)
    if time_constant is None:
        return base
    motor = dataclasses.replace(base.left, time_constant=time_constant)
    return dataclasses.replace(base, left=motor, right=motor)


def _turn_at_rest(params: ControllerParams, pp: plant.PlantParams, theta: float) -> float:
    """Turn on the spot from rest to ``theta``; the true heading error once at rest."""
    controller, state = core.Controller(params), plant.PlantState()
    t, earlier = 0.0, ()

    def telemetry(at: float) -> core.Telemetry:
        left, right = plant.encoder_counts(pp, state)
        return core.Telemetry(round(at * 1e6), left, right)

    commands: tuple[core.Command, ...] = ()
    reached_at = None
    for k in range(200):
        if k == 1:
            commands = (core.Goal(0.0, 0.0, theta, t),)
        out = controller.tick(core.TickInput(now=t, telemetry=telemetry(t), commands=commands,
                                             earlier=earlier))
        commands = ()
        if any(e.kind == "goal_reached" for e in out.events):
            reached_at = k
        samples = []
        for j in range(1, SAMPLES + 1):
            state = plant.step(pp, state, plant.PlantInput(out.pwm_left, out.pwm_right),
                               PERIOD / SAMPLES)
            if j < SAMPLES:
                samples.append(telemetry(t + j * PERIOD / SAMPLES))
        earlier, t = tuple(samples), t + PERIOD
        if reached_at is not None and k - reached_at >= 10:  # 1 s after: at rest
            assert max(abs(state.left.speed), abs(state.right.speed)) < 1e-3
            return math.remainder(theta - state.pose.theta, 2 * math.pi)
    raise AssertionError(f"turn to {theta} not reached")


@pytest.mark.parametrize("theta", TURNS)
def test_a_turn_on_the_spot_comes_to_rest_near_its_heading(theta: float) -> None:
    params = ControllerParams()
    error = _turn_at_rest(params, _plant(params), theta)
    # within half the tolerance at rest (aimed at the heading itself: up to 0.044 rad past it)
    assert abs(error) <= params.goal.polar.heading_tolerance / 2


@pytest.mark.parametrize("theta", TURNS)
def test_a_turn_with_slower_motors_comes_to_rest_within_the_tolerance(theta: float) -> None:
    params = ControllerParams()
    error = _turn_at_rest(params, _plant(params, time_constant=0.1), theta)
    # 0.1 s motors coast further: 0.053-0.069 rad past the heading when aimed at it
    assert abs(error) <= params.goal.polar.heading_tolerance
