"""Controller.export_state / Controller.restore: a restored controller goes on bit for bit.

A long seeded random run closes the loop on the simulated base (robotd.sim.plant) with
cmd_vels, goals, stops, the three tuning experiments, bad commands, link drops, telemetry
gaps, MCU clock jumps, irregular host times and parameter changes (gains, geometry, limits,
goal law). Its inputs are then replayed from every tick's exported state.
"""

from __future__ import annotations

import copy
import json
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core import controller_state
from robotd.core.controller import (
    CmdVel,
    Command,
    Controller,
    ControllerParams,
    Goal,
    Stop,
    Telemetry,
    TickInput,
    TickOutput,
    Tune,
    TuneAlive,
)
from robotd.core.params import GoalParams
from robotd.core.pid import PidParams
from robotd.sim import plant

T = 0.1
PLANT = plant.PlantParams(step=0.01)


def exact(out: TickOutput) -> str:
    """An output's JSON form and repr together: equal strings mean equal bits (NaN too)."""
    return json.dumps(out.to_dict()) + repr(out)


def through_json(state: dict[str, Any]) -> dict[str, Any]:
    back: dict[str, Any] = json.loads(json.dumps(state, allow_nan=False))
    return back


# --- a random run ---------------------------------------------------------------------------

PARAMS: tuple[ControllerParams, ...] = (
    ControllerParams(),
    ControllerParams(
        pid_left=PidParams(kp=5.0, ki=30.0, kd=0.05, derivative_filter_tau=0.05, ff_static=20.0),
        pid_right=PidParams(
            kp=7.0, ki=45.0, reference_tau=0.15, anti_windup="clamping", ff_velocity=10.0
        ),
        max_wheel_speed=9.0,
        standstill_speed=0.2,
    ),
    ControllerParams(
        geometry={"counts_per_rev_left": 370.0, "odometry_method": "euler"},
        goal=GoalParams(method="course"),
        cmd_timeout=0.3,
    ),
    ControllerParams(
        pid_left=PidParams(kp=6.0, ki=40.0, kd=0.02, derivative_on="measurement"),
        limits={
            "linear": {"max_velocity": 0.4, "max_acceleration": 0.8, "max_jerk": 5.0},
            "angular": {"max_velocity": 3.0},
        },
        telemetry_timeout=0.25,
    ),
    ControllerParams(geometry={"invert_left": True}, pwm_max=200),
)


def random_command(rng: random.Random, now: float) -> Command:
    kind = rng.choice(("cmd_vel", "cmd_vel", "goal", "stop", "tune", "bad"))
    t = now - rng.uniform(0.0, 0.05)
    if kind == "cmd_vel":
        if rng.random() < 0.2:
            return CmdVel(0, 0, t)  # ints: what a Python caller may send
        return CmdVel(rng.uniform(-0.4, 0.4), rng.uniform(-3.0, 3.0), t)
    if kind == "goal":
        theta = None if rng.random() < 0.5 else rng.uniform(-3.0, 3.0)
        return Goal(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), theta, t)
    if kind == "stop":
        return Stop(t)
    if kind == "tune":
        wheel = rng.choice(("left", "right"))
        experiment = rng.choice(("step", "relay", "ultimate"))
        target = rng.choice((-1.0, 1.0)) * rng.uniform(3.0, 8.0)
        return Tune(
            wheel,
            experiment,
            target,
            rng.choice((60, 80.0, 120.0)),
            rng.uniform(0.5, 3.0),
            t,
            kp=rng.uniform(5.0, 40.0) if experiment == "ultimate" else None,
            hysteresis=rng.choice((0.0, 0.2)),
        )
    return rng.choice(
        (
            CmdVel(math.nan, 0.0, t),
            Goal(math.inf, 0.0, None, t),
            Tune("middle", "step", 5.0, 60.0, 1.0, t),
            Tune("left", "relay", 5.0, 1e6, 1.0, t),
        )
    )


@dataclass
class Run:
    inputs: list[TickInput]
    outputs: list[TickOutput]
    states: list[dict[str, Any]]
    """states[k]: exported right before tick k (states[len] after the last tick)."""
    params: list[ControllerParams]
    """params[k]: the controller's parameters right before tick k."""


def random_run(seed: int, ticks: int) -> Run:
    rng = random.Random(seed)
    ctl = Controller()
    body = plant.PlantState()
    run = Run([], [], [], [])
    now, mcu_us, down_until, quiet_until = 0.0, 1_000_000, -1, 0
    client_there = True
    for k in range(ticks):
        r = rng.random()
        step = T if r < 0.95 else rng.choice((0.0, -0.05, 0.03, 0.13, 0.2, 0.7, 2.0))
        now = round(now + step, 6)
        if rng.random() < 0.005:
            down_until = k + rng.randint(1, 8)
        link_up = k >= down_until
        telemetry = None
        if link_up and rng.random() < 0.97:
            mcu_us = (mcu_us + rng.choice((100_000, 100_000, 100_000, 0, 97_000))) % (1 << 32)
            if rng.random() < 0.005:
                mcu_us = rng.randrange(1 << 32)  # an MCU restart
            telemetry = Telemetry(mcu_us, *plant.encoder_counts(PLANT, body))
        commands: tuple[Command, ...] = ()
        if k >= quiet_until:  # then leave the command time to act
            commands = tuple(random_command(rng, now) for _ in range(rng.choice((1, 1, 1, 2))))
            quiet_until = k + rng.randint(1, 50)
        if rng.random() < 0.02:  # an experiment's client goes away, or comes back
            client_there = not client_there
        if client_there and rng.random() < 0.8:  # its keep-alives; silent long: the deadman
            commands += (TuneAlive(now - rng.uniform(0.0, 0.05)),)
        params = rng.choice(PARAMS) if rng.random() < 0.02 else None
        inp = TickInput(now, telemetry, link_up, commands, params)
        run.params.append(ctl.params)
        run.states.append(ctl.export_state())
        out = ctl.tick(inp)
        run.inputs.append(inp)
        run.outputs.append(out)
        pwm_l = -out.pwm_left if ctl.params.geometry.invert_left else out.pwm_left
        body = plant.step(PLANT, body, plant.PlantInput(pwm_l, out.pwm_right), T)
    run.states.append(ctl.export_state())
    return run


SEEDS = (1, 2, 8)


@pytest.fixture(scope="module")
def runs() -> list[Run]:
    return [random_run(seed, 700) for seed in SEEDS]


@pytest.fixture(scope="module", params=range(len(SEEDS)), ids=[f"seed{s}" for s in SEEDS])
def run(runs: list[Run], request: pytest.FixtureRequest) -> Run:
    return runs[request.param]


def test_the_runs_cover_every_mode_and_experiment(runs: list[Run]) -> None:
    outputs = [o for r in runs for o in r.outputs]
    assert {o.mode for o in outputs} == {"stop", "link_down", "tuning", "goal", "velocity", "idle"}
    phases = {o.tune.phase for o in outputs if o.tune is not None}
    assert phases == {"step", "relay", "settle", "trial"}
    kinds = {e.kind for o in outputs for e in o.events}
    assert {"goal_reached", "tune_done", "tune_aborted", "config_applied", "rejected"} <= kinds
    details = {e.detail.split(": ", 1)[-1] for o in outputs for e in o.events
               if e.kind == "tune_aborted"}
    assert "no keep-alive from its client for 1.0 s" in details  # the deadman, restored too
    assert {"cmd_timeout", "link_down", "link_up", "goal_aborted"} <= kinds
    # a parameter change while an experiment runs: the experiment keeps its start's PID
    assert any(
        i.params is not None and o.mode == "tuning"
        for r in runs
        for i, o in zip(r.inputs, r.outputs, strict=True)
    )


def test_restored_before_any_tick_goes_on_identically(run: Run) -> None:
    """From every tick's exported state: that tick's output and the state after it; from one
    tick in eight, the whole rest of the run."""
    n = len(run.inputs)
    for k in range(n):
        ctl = Controller.restore(run.params[k], through_json(run.states[k]))
        assert ctl.export_state() == run.states[k]
        last = n if k % 8 == 0 else k + 1
        for j in range(k, last):
            assert exact(ctl.tick(run.inputs[j])) == exact(run.outputs[j]), (k, j)
        assert ctl.export_state() == run.states[last], k


def test_exported_state_is_exact_json(run: Run) -> None:
    for state in run.states:
        text = json.dumps(state, allow_nan=False)
        assert json.loads(text) == state
        assert json.dumps(json.loads(text)) == text


def test_the_state_property_and_the_dict_agree(run: Run) -> None:
    ctl = Controller.restore(run.params[-1], run.states[-1])
    assert controller_state.from_dict(run.states[-1]) == ctl.state


def test_a_fresh_controller_exports_and_restores() -> None:
    fresh = Controller().export_state()
    assert fresh["version"] == controller_state.SCHEMA_VERSION
    assert fresh["tune"] is None and fresh["last_now"] is None
    assert Controller.restore(ControllerParams(), fresh).export_state() == fresh


def test_ints_in_commands_come_back_as_ints() -> None:
    """A command given in ints changes the output's JSON (1 vs 1.0): the state keeps them."""
    a = Controller()
    a.tick(TickInput(0, Telemetry(0, 0, 0), True, (CmdVel(0, 1, 0),)))
    b = Controller.restore(a.params, through_json(a.export_state()))
    assert b.state.velocity is not None and type(b.state.velocity.angular) is int
    nxt = TickInput(0.125, Telemetry(100_000, 3, 5))
    out = a.tick(nxt)
    assert out.cmd_w == 1 and json.dumps(out.to_dict()).count('"cmd_w": 1,') == 1
    assert exact(b.tick(nxt)) == exact(out)


# --- refused state dicts --------------------------------------------------------------------


@pytest.fixture(scope="module")
def tuning_state() -> dict[str, Any]:
    """A state with an ultimate experiment under way (its records all set)."""
    ctl = Controller()
    ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (Goal(1.0, 0.0, 0.5, 0.0),)))
    ctl.tick(TickInput(0.1, Telemetry(100_000, 40, 44), True, (CmdVel(0.1, 0.2, 0.1),)))
    ctl.tick(TickInput(0.2, Telemetry(200_000, 80, 90), True))
    tune = Tune("right", "ultimate", 6.0, 100.0, 2.0, 0.25, kp=20.0)
    ctl.tick(TickInput(0.3, Telemetry(300_000, 120, 130), True, (tune,)))
    state = ctl.export_state()
    assert state["tune"]["settle"] is not None
    return state


Edit = Callable[[dict[str, Any]], None]


def _set(path: str, value: object) -> Edit:
    *parents, last = path.split(".")

    def edit(d: dict[str, Any]) -> None:
        for p in parents:
            d = d[p]
        d[last] = value

    return edit


def _delete(path: str) -> Edit:
    *parents, last = path.split(".")

    def edit(d: dict[str, Any]) -> None:
        for p in parents:
            d = d[p]
        del d[last]

    return edit


REFUSED: list[tuple[Edit, str]] = [
    (_set("version", 2), "schema version 2 is not 1"),
    (_set("version", "1"), "schema version '1'"),
    (_delete("version"), "missing key(s) version"),
    (_set("pid_left.integral", 10**400), "pid_left.integral must be a finite number, got 1000"),
    (_set("last_now", -(10**400)), "state.last_now must be a finite number, got -1000"),
    (_delete("limiter"), "state: missing key(s) limiter"),
    (_set("extra", 1), "state: unknown key(s) 'extra'"),
    (_delete("odometry.pose.theta"), "state.odometry.pose: missing key(s) theta"),
    (_set("tune.command.colour", "red"), "state.tune.command: unknown key(s) 'colour'"),
    (_delete("tune.wheel_pid.kp"), "state.tune.wheel_pid: missing key(s) kp"),
    (_set("pid_left.integral", "lots"), "state.pid_left.integral must be a finite number, got"),
    (_set("pid_left.integral", True), "state.pid_left.integral must be a finite number"),
    (_set("pid_left.integral", "NaN"), "state.pid_left.integral must be a finite number"),
    (_set("pid_right.d_filtered", math.inf), "state.pid_right.d_filtered must be a finite"),
    (_set("pid_right.prev_error", [1.0]), "state.pid_right.prev_error must be a finite number"),
    (_set("odometry.v", "NaN"), "state.odometry.v must be a finite number, got 'NaN'"),
    (_set("odometry.pose.x", None), "state.odometry.pose.x must be a finite number"),
    (
        _set("velocity", {"linear": "1.0", "angular": 0.0, "t": 0.0}),
        "state.velocity.linear must be a finite number",
    ),
    (
        _set("goal", {"x": 0.0, "y": 0.0, "theta": math.inf, "t": 0.0}),
        "state.goal.theta must be a finite number",
    ),
    (_set("goal", {"x": 0.0, "y": 0.0, "t": 0.0}), "state.goal: missing key(s) theta"),
    (_set("last_now", "Infinity"), "state.last_now must be a finite number"),
    (_set("odometry.last_left", 1.5), "state.odometry.last_left must be an integer"),
    (_set("odometry.last_us", 1 << 32), "state.odometry.last_us must be in [0, 4294967296)"),
    (_set("odometry.ref_left", None), "ref_left, ref_right, ref_us must be all null"),
    (_set("odometry.measured", 1), "state.odometry.measured must be true or false"),
    (_set("counts", [1, 2, 3]), "state.counts must be a pair"),
    (_set("counts", [1, 2.0]), "state.counts[1] must be an integer"),
    (_set("measured", "fast"), "state.measured must be a pair"),
    (_set("limiter.last", [0.0, "x"]), "state.limiter.last[1] must be a finite number"),
    (_set("stopped", 0), "state.stopped must be true or false"),
    (_set("mode", "dance"), "state.mode must be one of stop, link_down, tuning"),
    (_set("goal_direction", 2), "state.goal_direction must be null, 1 or -1"),
    (_set("goal_direction", True), "state.goal_direction must be null, 1 or -1"),
    (_set("goal", [1, 2]), "state.goal must be an object"),
    (_set("tune.command.wheel", "middle"), "state.tune.command.wheel must be one of left, right"),
    (_set("tune.command.experiment", "relay"), "state.tune.pid must be null in a 'relay' run"),
    (_set("tune.settle", None), "state.tune.settle must be an object in a 'ultimate' run"),
    (_set("tune.command.kp", None), "state.tune.command.kp must be > 0 for ultimate"),
    (_set("tune.command.amplitude", 0), "state.tune.command.amplitude must be > 0, got 0"),
    (_set("tune.command.duration", -1.0), "state.tune.command.duration must be > 0"),
    (_set("tune.command.amplitude", 1e7), "state.tune.command: no valid PID for this"),
    (_set("tune.command.kp", 1e5), "state.tune.command: no valid PID for this experiment"),
    (_set("tune.wheel_pid.kp", -1.0), "state.tune.wheel_pid: 1 validation error"),
    (_set("tune.wheel_pid.anti_windup", "sometimes"), "anti_windup"),
]


@pytest.mark.parametrize(("edit", "message"), REFUSED)
def test_a_bad_state_is_refused_with_a_clear_message(
    tuning_state: dict[str, Any], edit: Edit, message: str
) -> None:
    assert Controller.restore(ControllerParams(), tuning_state).export_state() == tuning_state
    bad = copy.deepcopy(tuning_state)
    edit(bad)
    with pytest.raises(ValueError, match=r"^controller state: ") as info:
        Controller.restore(ControllerParams(), bad)
    assert message in str(info.value)


@pytest.mark.parametrize("bad", [None, [], "state", 3])
def test_not_a_dict_is_refused(bad: Any) -> None:
    with pytest.raises(ValueError, match="controller state: must be an object"):
        Controller.restore(ControllerParams(), bad)


# --- any damage: refused, or a controller that ticks ----------------------------------------


def _bases() -> list[dict[str, Any]]:
    """States with each optional record set: a goal, a velocity, each experiment."""
    out = []
    for command in (
        Goal(0.5, 0.2, 1.0, 0.0),
        CmdVel(0.2, 0.5, 0.1),
        *(Tune("left", e, 6.0, 100.0, 2.0, 0.0, kp=20.0) for e in ("step", "relay", "ultimate")),
    ):
        ctl = Controller()
        ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True))
        ctl.tick(TickInput(0.1, Telemetry(100_000, 40, 44), True, (command,)))
        ctl.tick(TickInput(0.2, Telemetry(200_000, 80, 90), True))
        out.append(ctl.export_state())
    return out


BASES = _bases()


def _leaves(d: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(d, dict):
        return [p for k, v in d.items() for p in _leaves(v, (*path, k))] + [path]
    if isinstance(d, list):
        return [p for i, v in enumerate(d) for p in _leaves(v, (*path, i))] + [path]
    return [path]


PLACES = [(b, p) for b, base in enumerate(BASES) for p in _leaves(base) if p]
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.sampled_from([10**400, -(1 << 31) - 1, 1 << 32])
    | st.floats()
    | st.sampled_from(["NaN", "Infinity", "-Infinity", "left", "ultimate", "idle", "x", ""]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=4,
)


@settings(max_examples=400, deadline=None)
@given(place=st.sampled_from(PLACES), value=json_values)
def test_any_damaged_state_is_refused_or_ticks(place: tuple[int, tuple[Any, ...]], value: Any):
    base, path = place
    bad = copy.deepcopy(BASES[base])
    target = bad
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    try:
        ctl = Controller.restore(ControllerParams(), bad)
    except ValueError as exc:
        assert str(exc).startswith("controller state: ")
        return
    for k in range(3, 6):
        out = ctl.tick(TickInput(k * T, Telemetry(k * 100_000, 40 * k, 45 * k), True))
        assert abs(out.pwm_left) <= 255 and abs(out.pwm_right) <= 255


def test_a_state_written_before_the_measured_flag_reads_as_measured_once_sampled() -> None:
    """Old logs: the odometry had no ``measured``; a speed counted from the first sample on."""
    ctl = Controller()
    ctl.tick(TickInput(0.0, Telemetry(1000, 0, 0), True, ()))
    d = ctl.export_state()
    assert d["odometry"]["measured"] is False  # one sample: none measured yet
    del d["odometry"]["measured"]
    assert Controller.restore(ControllerParams(), d).state.odometry.measured is True
    fresh = Controller().export_state()
    del fresh["odometry"]["measured"]
    assert Controller.restore(ControllerParams(), fresh).state.odometry.measured is False
    d["odometry"] = {**d["odometry"], "last_left": None, "last_right": None, "last_us": None,
                     "ref_left": None, "ref_right": None, "ref_us": None, "measured": True}
    with pytest.raises(ValueError, match="measured speeds without a sample"):
        Controller.restore(ControllerParams(), d)
