"""Control quality on the simulated base, stepped in simulated time (fast, deterministic).

The plant is ``robotd.sim.plant`` (first-order motors, quantised encoders, exact arcs every
1 ms); the controller is ``robotd.core.controller.Controller``, ticked every T with the
encoder counts and MCU microseconds the firmware would report at that instant. No clock, no
I/O: every number here is the same on every machine.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.report import Figure, at_most
from robotd.core import controller as core
from robotd.core.controller import Tune
from robotd.core.odometry import Odometry
from robotd.core.params import ControllerParams
from robotd.sim import plant
from robotd.tuning_session import relay_result, step_result, with_gains
from robotd.tuning_sim import simulate

PERIOD = 0.1


@dataclass
class SimRobot:
    """Plant + controller, ticked every ``period`` seconds of simulated time; the encoders are
    sampled ``samples_per_tick`` times per period (5: a 20 ms TelemetryBatch per 100 ms tick),
    and the controller gets every sample, as the daemon does."""

    params: ControllerParams
    plant_params: plant.PlantParams
    period: float = PERIOD
    samples_per_tick: int = 1

    def __post_init__(self) -> None:
        self.state = plant.PlantState()
        self.controller = core.Controller(self.params)
        self.k = 0
        self.pwm = (0, 0)
        self.earlier: tuple[core.Telemetry, ...] = ()  # the samples between two ticks
        self._t = 0.0

    @property
    def now(self) -> float:
        return self.k * self.period

    def counts(self) -> tuple[int, int]:
        return plant.encoder_counts(self.plant_params, self.state)

    def telemetry(self) -> core.Telemetry:
        left, right = self.counts()
        return core.Telemetry(round(self._t * 1e6) % (1 << 32), left, right)

    def tick(self, commands: tuple[core.Command, ...] = ()) -> core.TickOutput:
        out = self.controller.tick(core.TickInput(
            now=self.now, telemetry=self.telemetry(), commands=commands, earlier=self.earlier))
        self.pwm = (out.pwm_left, out.pwm_right)
        n, earlier = self.samples_per_tick, []
        for j in range(1, n + 1):
            self.state = plant.step(
                self.plant_params, self.state, plant.PlantInput(*self.pwm), self.period / n
            )
            self._t = self.now + j * self.period / n
            if j < n:
                earlier.append(self.telemetry())
        self.earlier = tuple(earlier)
        self.k += 1
        self._t = self.now
        return out


def default_plant(controller: ControllerParams) -> plant.PlantParams:
    g = controller.geometry
    return plant.PlantParams(
        encoder=plant.EncoderParams(counts_per_rev=round(g.counts_per_rev_left)),
        radius=g.radius,
        track=g.track,
    )


# --- odometry: euler vs exact over a 10 m curvy path ----------------------------------------


def curvy_command(t: float) -> tuple[float, float]:
    """A path that keeps turning one way with varying curvature (no symmetric cancelling)."""
    return 0.3, 0.9 + 0.7 * math.sin(2 * math.pi * t / 7.0)


def odometry_errors(
    path_length: float = 10.0,
    command: Callable[[float], tuple[float, float]] = curvy_command,
    period: float = PERIOD,
) -> dict[str, float]:
    """Endpoint position error (m) of each odometry method against the plant's true pose, from
    the newest sample of each tick, and (``every_sample``, exact arcs) from all five."""
    params = ControllerParams(period=period)
    robot = SimRobot(params, default_plant(params), period, samples_per_tick=5)
    g = params.geometry
    odos = {
        m: Odometry(g.radius, g.track, g.counts_per_rev_left, g.counts_per_rev_right,
                    "exact" if m == "every_sample" else m)
        for m in ("euler", "midpoint", "exact", "every_sample")
    }
    travelled = 0.0
    last = robot.state.pose
    while travelled < path_length:
        v, w = command(robot.now)
        tel = robot.telemetry()
        odos["every_sample"].advance([(e.left, e.right, e.mcu_us) for e in robot.earlier])
        for odo in odos.values():
            odo.update(tel.left, tel.right, tel.mcu_us)
        robot.tick((core.CmdVel(v, w, robot.now),))
        pose = robot.state.pose
        travelled += math.hypot(pose.x - last.x, pose.y - last.y)
        last = pose
    tel = robot.telemetry()
    truth = robot.state.pose
    out = {"travelled": travelled}
    odos["every_sample"].advance([(e.left, e.right, e.mcu_us) for e in robot.earlier])
    for m, odo in odos.items():
        p = odo.update(tel.left, tel.right, tel.mcu_us).pose
        out[m] = math.hypot(p.x - truth.x, p.y - truth.y)
    return out


# --- a wheel-speed step: autotuned (relay) gains vs the course's plain Z-N gains -------------

STEP_TARGET = 8.0  # rad/s, as docs/tuning.md


def step_figures() -> list[Figure]:
    """What ``robotctl tune --method relay`` then ``robotctl step`` give on the simulated base,
    through the project's own pipeline (robotd.tuning_session: relay experiment in the
    controller, relay_result -> K_u, P_u -> Tyreus-Luyben / Ziegler-Nichols PI)."""
    params = ControllerParams()
    relay = simulate(Tune("left", "relay", STEP_TARGET, 60.0, 8.0, 0.0, hysteresis=0.3), params)
    tuned = relay_result(relay.trace)

    def step(gains: Any, reference_tau: float | None = None) -> tuple[float, float, float, str]:
        p = params if gains is None else with_gains(params, "left", gains, reference_tau)
        r = step_result(simulate(Tune("left", "step", STEP_TARGET, 255.0, 3.0, 0.0), p).trace)
        settle = r.ticks(r.metrics.settling_time)
        g = p.pid_left
        return (r.metrics.overshoot, math.inf if settle is None else settle,
                abs(r.steady_state_error) / STEP_TARGET * 100.0, f"({g.kp:.3g}, {g.ki:.3g})")

    # What `robotctl tune --apply` sets: the gentler rule's gains and the fitted time constant
    # as the PID's reference model.
    tau = None if tuned.model is None else tuned.model.time_constant
    auto = step(tuned.gains["tyreus-luyben"].parallel, tau)
    zn = step(tuned.gains["zn"].parallel)
    default = step(None)
    ctx = (f"relay -> K_u={tuned.k_u:.3g}, P_u={tuned.p_u:.3g} s ({tuned.basis}); step 0->"
           f"{STEP_TARGET:g} rad/s at 10 Hz, 5% band, feedforward as configured")
    return [
        Figure("step_overshoot_autotuned", auto[0], "%", "<= 5 %", check=at_most(5.0),
               note=f"Tyreus-Luyben PI (kp, ki)={auto[3]}, reference model tau={tau}; {ctx}"),
        Figure("step_settling_autotuned", auto[1], "ticks", "<= 5 ticks", check=at_most(5.0)),
        Figure("step_sse_autotuned", auto[2], "%", "<= 1 %", check=at_most(1.0)),
        Figure("step_overshoot_zn", zn[0], "%", "(context)",
               note=f"the course's Ziegler-Nichols PI on the same K_u/P_u: (kp, ki)={zn[3]}"),
        Figure("step_settling_zn", zn[1], "ticks", "(context)"),
        Figure("step_sse_zn", zn[2], "%", "(context)"),
        Figure("step_overshoot_default", default[0], "%", "(context)",
               note=f"the daemon's default wheel PI (kp, ki)={default[3]}"),
        Figure("step_settling_default", default[1], "ticks", "(context)"),
    ]


# --- go-to-pose over seeded random goals -----------------------------------------------------


def trapezoid_time(distance: float, v_max: float, a_max: float) -> float:
    """Minimum time to move ``distance`` from rest to rest under |v| <= v_max, |a| <= a_max."""
    distance = abs(distance)
    if distance == 0.0:
        return 0.0
    if distance >= v_max * v_max / a_max:
        return distance / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance / a_max)


def min_time_bound(
    x: float, y: float, theta: float, v_max: float, a_max: float, w_max: float, alpha_max: float
) -> float:
    """A lower bound on the time from rest at the origin (heading 0) to rest at the goal: it
    must cover the straight-line distance and turn at least the heading difference."""
    turn = abs(math.atan2(math.sin(theta), math.cos(theta)))
    return max(trapezoid_time(math.hypot(x, y), v_max, a_max),
               trapezoid_time(turn, w_max, alpha_max))


@dataclass(frozen=True)
class GoalRun:
    goal: tuple[float, float, float]
    position_error: float  # m, true pose vs goal, after the robot has stopped
    heading_error: float  # rad
    time: float  # s from the goal to rest after goal_reached (both true wheels still)
    bound: float  # s, min_time_bound
    reached: bool
    wheel_peak: float  # the fastest true wheel speed over the wheels' limit (1 = at it)

    @property
    def ratio(self) -> float:
        return self.time / self.bound


REST_SPEED = 0.05
"""rad/s: a true wheel slower than this is at rest (the time of a goal ends there)."""


def wheel_limit(params: ControllerParams) -> float:
    """rad/s: the fastest a wheel is ever asked to turn by the go-to limits (max_wheel_speed
    when set, else v_max and w_max together)."""
    g, pol = params.geometry, params.goal.polar
    limit = (pol.max_linear + pol.max_angular * g.track / 2.0) / g.radius
    return min(limit, params.max_wheel_speed or math.inf)


def goto_runs(
    n: int = 20, seed: int = 1, timeout: float = 40.0, params: ControllerParams | None = None
) -> list[GoalRun]:
    rng = random.Random(seed)
    params = params or ControllerParams()
    pol, lim = params.goal.polar, params.limits
    v_max = min(pol.max_linear, lim.linear.max_velocity or math.inf)
    w_max = min(pol.max_angular, lim.angular.max_velocity or math.inf)
    a_max = lim.linear.max_acceleration or math.inf
    alpha_max = lim.angular.max_acceleration or math.inf
    runs = []
    for _ in range(n):
        r, bearing = rng.uniform(0.5, 2.0), rng.uniform(-math.pi, math.pi)
        gx, gy, gth = r * math.cos(bearing), r * math.sin(bearing), rng.uniform(-math.pi, math.pi)
        robot = SimRobot(params, default_plant(params))
        robot.tick()  # first telemetry: link up
        start = robot.now
        out = robot.tick((core.Goal(gx, gy, gth, robot.now),))
        reached_at = None
        peak = 0.0
        while robot.now - start < timeout:
            peak = max(peak, abs(robot.state.left.speed), abs(robot.state.right.speed))
            if reached_at is None and any(e.kind == "goal_reached" for e in out.events):
                reached_at = out.now
            if reached_at is not None and max(abs(robot.state.left.speed),
                                              abs(robot.state.right.speed)) < REST_SPEED:
                reached_at = robot.now
                break
            out = robot.tick()
        for _ in range(int(1.0 / robot.period)):  # and it stays at rest
            robot.tick()
        p = robot.state.pose
        err = math.hypot(p.x - gx, p.y - gy)
        herr = abs(math.atan2(math.sin(gth - p.theta), math.cos(gth - p.theta)))
        bound = min_time_bound(gx, gy, gth, v_max, a_max, w_max, alpha_max)
        t = math.inf if reached_at is None else reached_at - start
        runs.append(GoalRun((gx, gy, gth), err, herr, t, bound, reached_at is not None,
                            peak / wheel_limit(params)))
    return runs


def goto_figures(n: int = 20, seed: int = 1) -> list[Figure]:
    runs = goto_runs(n, seed)
    pos = max(r.position_error for r in runs)
    head = math.degrees(max(r.heading_error for r in runs))
    ratios = [r.ratio for r in runs]
    reached = sum(r.reached for r in runs)
    note = (f"{n} goals (seed {seed}), 0.5-2 m away, any heading; polar law, default gains; "
            f"{reached}/{n} reached; error of the true (plant) pose 1 s after coming to rest")
    bound = ("time from the goal to rest (true wheels < 0.05 rad/s) over max(trapezoid "
             "distance, trapezoid turn) under v 0.3 m/s, a 1 m/s^2, w 2 rad/s, alpha 8 rad/s^2")
    goals = [
        Figure(f"goto_goal_{i + 1:02d}", r.ratio, "x bound", "(context)",
               note=f"goal ({r.goal[0]:+.2f} m, {r.goal[1]:+.2f} m, "
               f"{math.degrees(r.goal[2]):+.0f} deg): {r.time:.1f} s / {r.bound:.2f} s, "
               f"error {1000 * r.position_error:.1f} mm {math.degrees(r.heading_error):.1f} deg")
        for i, r in enumerate(runs)
    ]
    return [
        Figure("goto_position_error_max", pos, "m", "<= 0.02 m", check=at_most(0.02), note=note),
        Figure("goto_heading_error_max", head, "deg", "<= 3 deg", check=at_most(3.0)),
        Figure("goto_time_ratio_median", float(np.median(ratios)), "x bound", "<= 1.3x",
               check=at_most(1.3), note=bound),
        Figure("goto_time_ratio_max", max(ratios), "x bound", "<= 1.8x", check=at_most(1.8)),
        Figure("goto_wheel_peak", 100.0 * max(r.wheel_peak for r in runs), "% of limit",
               "<= 105 %", check=at_most(105.0),
               note="fastest true wheel speed over the wheel speed the limits allow "
               "((max_linear + max_angular * b / 2) / r)"),
        *goals,
    ]


def odometry_figures() -> list[Figure]:
    e = odometry_errors()
    ratio = e["euler"] / e["exact"] if e["exact"] > 0 else math.inf
    return [
        Figure("odom_error_euler", e["euler"], "m", "(context)",
               note=f"endpoint error after {e['travelled']:.2f} m of a curvy path at 10 Hz; "
               f"midpoint {e['midpoint']:.4g} m"),
        Figure("odom_error_exact", e["exact"], "m", "(context)",
               note=f"the newest sample of each tick only; euler/exact = {ratio:.1f}x"),
        Figure("odom_error_every_sample", e["every_sample"], "m", "<= 0.7 mm",
               check=lambda v, _f: v <= 0.7e-3,
               note="exact arcs over every 20 ms sample (TelemetryBatch), as robotd integrates"),
    ]


def figures() -> list[Figure]:
    return [*odometry_figures(), *step_figures(), *goto_figures()]
