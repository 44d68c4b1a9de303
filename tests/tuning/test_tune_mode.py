"""The controller's tuning mode, closed loop on the simulated base (robotd.sim.plant)."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core.controller import (
    ULTIMATE_START,
    CmdVel,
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
from robotd.core.pid import PidParams
from robotd.sim import plant
from robotd.tuning_sim import simulate

T = 0.1


def relay(**kw: object) -> Tune:
    args: dict[str, object] = {
        "wheel": "left",
        "experiment": "relay",
        "target": 8.0,
        "amplitude": 60.0,
        "duration": 3.0,
        "t": 0.0,
    }
    args.update(kw)
    return Tune(**args)  # type: ignore[arg-type]


def kinds(sim_outputs, kind: str) -> list[tuple[int, str]]:
    return [(k, e.detail) for k, o in enumerate(sim_outputs) for e in o.events if e.kind == kind]


def test_relay_runs_for_its_duration_then_holds_pwm_0() -> None:
    sim = simulate(relay(duration=3.0), extra_ticks=10)
    modes = [o.mode for o in sim.outputs]
    assert modes[:30] == ["tuning"] * 30  # ticks at 0.0 .. 2.9 s
    assert modes[30:] == ["stop"] * (len(modes) - 30)
    assert kinds(sim.outputs, "tune_started")[0][0] == 0
    assert kinds(sim.outputs, "tune_done") == [(30, "relay left: duration 3.0 s reached")]
    assert not kinds(sim.outputs, "tune_aborted")
    assert sim.trace.end.startswith("tune_done")
    assert len(sim.trace.samples) == 30
    # after the end the wheel coasts to rest at PWM 0, held as after a stop
    assert all(o.pwm_left == 0 for o in sim.outputs[30:]) and abs(sim.final.left.speed) < 0.5


def test_only_one_wheel_moves_the_robot_pivots() -> None:
    sim = simulate(relay(wheel="right", duration=2.0))
    assert all(o.pwm_left == 0 for o in sim.outputs)
    assert sim.final.left.angle == 0.0 and sim.final.right.angle > 0
    # a pivot about the held (left) wheel: the robot turns left, its centre moves on a
    # circle of radius track/2 around that wheel
    pose = sim.final.pose
    turned = sim.final.right.angle * 0.033 / 0.16
    assert pose.theta == pytest.approx(plant.wrap_angle(turned), abs=1e-6)
    assert math.hypot(pose.x, pose.y - 0.08) == pytest.approx(0.08, abs=1e-6)


def test_relay_switches_bias_plus_minus_amplitude() -> None:
    sim = simulate(relay(amplitude=40.0, bias=100.0, hysteresis=0.2))
    pwms = {s.pwm for s in sim.trace.samples}
    assert pwms == {60, 140}
    statuses = [o.tune for o in sim.outputs if o.tune is not None]
    assert {s.relay for s in statuses} == {1, -1}
    assert all(s.bias == 100.0 and s.phase == "relay" for s in statuses)


def test_default_bias_is_the_wheels_feedforward() -> None:
    p = ControllerParams()
    sim = simulate(relay())
    ff = p.pid_left.ff_static + p.pid_left.ff_velocity * 8.0
    assert sim.outputs[0].tune is not None and sim.outputs[0].tune.bias == ff


def test_ultimate_settles_under_the_pid_then_p_only() -> None:
    sim = simulate(Tune("left", "ultimate", 8.0, 255.0, 4.0, 0.0, kp=20.0))
    phases = [s.phase for s in sim.trace.samples]
    assert phases == ["settle"] * 10 + ["trial"] * 30
    assert {s.target for s in sim.trace.samples[:10]} == {ULTIMATE_START * 8.0}
    trial = [o.left for o in sim.outputs if o.tune is not None and o.tune.phase == "trial"]
    assert all(w.i == 0.0 and w.d == 0.0 and w.target == 8.0 for w in trial)
    assert trial[3].p == pytest.approx(20.0 * (8.0 - trial[3].measured))


def test_stop_aborts_and_wins_at_once() -> None:
    sim = simulate(relay(duration=5.0), commands={12: [Stop(1.2)]}, extra_ticks=3)
    k, detail = kinds(sim.outputs, "tune_aborted")[0]
    assert (k, detail) == (12, "relay left: stopped")
    assert sim.outputs[12].mode == "stop"
    assert all(o.pwm_left == o.pwm_right == 0 for o in sim.outputs[12:])
    assert len(sim.trace.samples) == 12
    assert sim.trace.end == "tune_aborted: relay left: stopped"


@pytest.mark.parametrize(
    ("command", "reason", "mode"),
    [
        (CmdVel(0.0, 0.0, 1.0), "preempted by cmd_vel", "velocity"),
        (Goal(1.0, 0.0, None, 1.0), "preempted by a goal", "goal"),
        (relay(experiment="step", t=1.0), "preempted by a new tune", "tuning"),
    ],
)
def test_new_command_ends_the_experiment(command, reason: str, mode: str) -> None:
    sim = simulate(relay(duration=5.0), commands={10: [command]})
    assert kinds(sim.outputs, "tune_aborted") == [(10, f"relay left: {reason}")]
    assert sim.outputs[10].mode == mode


def test_link_down_aborts() -> None:
    ctl, state, pp = Controller(), plant.PlantState(), plant.PlantParams()
    outs = []
    for k in range(20):
        up = k < 8
        left, right = plant.encoder_counts(pp, state)
        tel = Telemetry(k * 100_000, left, right) if up else None
        cmds = (relay(),) if k == 0 else ()
        out = ctl.tick(TickInput(k * T, tel, up, cmds))
        outs.append(out)
        state = plant.step(pp, state, plant.PlantInput(out.pwm_left, out.pwm_right), T)
    assert kinds(outs, "tune_aborted") == [(8, "relay left: link down")]
    assert [o.mode for o in outs[8:]] == ["link_down"] * 12
    assert ctl.state.tune is None


def test_a_stop_before_the_tune_in_the_same_tick_does_not_cancel_it() -> None:
    sim = simulate(relay(), commands={0: []})
    assert sim.outputs[0].mode == "tuning"
    ctl = Controller()
    out = ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (relay(), Stop(0.0))))
    assert out.mode == "stop"
    assert [e.kind for e in out.events][:3] == ["tune_started", "tune_aborted", "stop"]


@pytest.mark.parametrize(
    ("bad", "field"),
    [
        (relay(wheel="middle"), "wheel"),
        (relay(experiment="chirp"), "experiment"),
        (relay(target=0.0), "target"),
        (relay(target=math.nan), "target"),
        (relay(amplitude=0.0), "amplitude"),
        (relay(amplitude=300.0), "amplitude"),
        (relay(duration=-1.0), "duration"),
        (relay(duration=math.inf), "duration"),
        (relay(hysteresis=-0.1), "hysteresis"),
        (relay(experiment="ultimate"), "kp"),
        (relay(experiment="ultimate", kp=-3.0), "kp"),
        (relay(bias=230.0), "bias"),
        (relay(target="fast"), "target"),
    ],
)
def test_bad_tune_rejected_naming_the_field(bad: Tune, field: str) -> None:
    ctl = Controller()
    out = ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (bad,)))
    assert out.mode == "idle" and out.tune is None
    (event,) = [e for e in out.events if e.kind == "rejected"]
    assert event.detail.startswith(f"tune: {field}")


def test_max_wheel_speed_bounds_the_target() -> None:
    ctl = Controller(ControllerParams(max_wheel_speed=5.0))
    out = ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (relay(target=8.0),)))
    (event,) = [e for e in out.events if e.kind == "rejected"]
    assert "max_wheel_speed" in event.detail


@settings(max_examples=25, deadline=None)
@given(
    experiment=st.sampled_from(["step", "relay", "ultimate"]),
    wheel=st.sampled_from(["left", "right"]),
    target=st.floats(-18, 18).filter(lambda x: abs(x) > 0.5),
    amplitude=st.floats(1, 120),
    kp=st.floats(1, 200),
    hysteresis=st.floats(0, 1),
)
def test_amplitude_limit_never_exceeded(experiment, wheel, target, amplitude, kp, hysteresis):
    tune = Tune(
        wheel,
        experiment,
        target,
        amplitude,
        1.5,
        0.0,
        kp=kp if experiment == "ultimate" else None,
        hysteresis=hysteresis if experiment == "relay" else 0.0,
    )
    sim = simulate(tune)
    ff = 25.0 * math.copysign(1.0, target) + 11.0 * target  # the default feedforward
    if experiment == "relay" and abs(ff) + amplitude > 255:
        assert sim.outputs[0].events[0].kind == "rejected"  # bias +- d beyond pwm_max
        return
    assert sim.trace.end.startswith("tune_done")
    held = "right" if wheel == "left" else "left"
    for o in sim.outputs:
        if o.tune is None:
            continue
        pwm = getattr(o, f"pwm_{wheel}")
        assert isinstance(pwm, int)
        assert getattr(o, f"pwm_{held}") == 0
        if experiment == "relay":
            # bias +- amplitude is an integer PWM the float sum may miss by an ulp (38.2 - 1.2)
            assert o.tune.bias is not None
            assert abs(pwm - o.tune.bias) <= amplitude * (1 + 1e-12) + 1e-12
        else:
            assert abs(pwm) <= amplitude


def test_tuning_replays_bit_for_bit_through_json() -> None:
    ctl, state, pp = Controller(), plant.PlantState(), plant.PlantParams()
    inputs, outputs = [], []
    script = {0: [relay(hysteresis=0.1)], 25: [Tune("right", "ultimate", -6.0, 200, 2, 2.5, 30)]}
    for k in range(60):
        left, right = plant.encoder_counts(pp, state)
        commands = tuple(script.get(k, [TuneAlive(k * T)] if k % 3 else []))  # a client there
        inp = TickInput(k * T, Telemetry(k * 100_000, left, right), True, commands)
        out = ctl.tick(inp)
        inputs.append(inp)
        outputs.append(out)
        state = plant.step(pp, state, plant.PlantInput(out.pwm_left, out.pwm_right), T)
    assert {o.mode for o in outputs} == {"tuning", "stop"}  # PWM 0 held after its end
    ends = [(k, e.detail) for k, o in enumerate(outputs) for e in o.events
            if e.kind in ("tune_done", "tune_aborted")]
    assert ends == [(25, "relay left: preempted by a new tune"),
                    (45, "ultimate right: duration 2.0 s reached")]
    again = Controller()
    wire = [TickInput.from_dict(json.loads(json.dumps(i.to_dict()))) for i in inputs]
    assert [json.dumps(again.tick(i).to_dict()) for i in wire] == [
        json.dumps(o.to_dict()) for o in outputs
    ]
    assert again.state == ctl.state


def closed_loop(
    ctl: Controller, ticks: range, script: dict[int, TickInput], state: plant.PlantState
) -> tuple[list[TickOutput], plant.PlantState]:
    """Ticks of ``ctl`` on the simulated base; ``script`` replaces the input of some ticks.
    The experiment's client is there: a keep-alive every tick that is not scripted."""
    pp, outputs = plant.PlantParams(), []
    for k in ticks:
        inp = TickInput(k * T, Telemetry(k * 100_000, *plant.encoder_counts(pp, state)), True,
                        (TuneAlive(k * T),))
        scripted = script.get(k)
        if scripted is not None:
            inp = TickInput(inp.now, inp.telemetry, True, scripted.commands, scripted.params)
        out = ctl.tick(inp)
        outputs.append(out)
        state = plant.step(pp, state, plant.PlantInput(out.pwm_left, out.pwm_right), T)
    return outputs, state


def test_a_parameter_change_during_an_experiment_leaves_the_experiment_alone() -> None:
    """The run keeps the wheel PID of its start; the held wheel's PID takes the change."""
    start = TickInput(0.0, commands=(Tune("left", "step", 8.0, 200.0, 3.0, 0.0),))
    slower = ControllerParams(pid_left=PidParams(kp=1.0), pid_right=PidParams(kp=2.0, ki=5.0))
    plain, _ = closed_loop(Controller(), range(30), {0: start}, plant.PlantState())
    changed, _ = closed_loop(
        Controller(), range(30), {0: start, 10: TickInput(1.0, params=slower)}, plant.PlantState()
    )
    assert [o.left for o in changed] == [o.left for o in plain]
    assert [e.kind for e in changed[10].events] == ["config_applied"]
    assert all(o.mode == "tuning" for o in changed)


@pytest.mark.parametrize("experiment", ["step", "relay", "ultimate"])
def test_restored_mid_experiment_the_run_goes_on_identically(experiment: str) -> None:
    tune = Tune("right", experiment, -7.0, 150.0, 4.0, 0.0, kp=25.0, hysteresis=0.1)
    script = {0: TickInput(0.0, commands=(tune,))}
    whole, _ = closed_loop(Controller(), range(50), script, plant.PlantState())
    ctl = Controller()
    first, state = closed_loop(ctl, range(17), script, plant.PlantState())
    saved = json.loads(json.dumps(ctl.export_state()))
    assert saved["tune"]["command"]["experiment"] == experiment
    restored = Controller.restore(ctl.params, saved)
    rest, _ = closed_loop(restored, range(17, 50), script, state)
    assert [json.dumps(o.to_dict()) for o in first + rest] == [
        json.dumps(o.to_dict()) for o in whole
    ]
    assert kinds(whole, "tune_done") == [(40, f"{experiment} right: duration 4.0 s reached")]


def test_a_step_on_a_wheel_wired_backwards_is_aborted_and_pwm_0_held() -> None:
    """An encoder wired backwards: the step's loop drove the wheel ever faster the wrong way,
    at full PWM for the whole step, reported numbers, then the wheel's own loop kept it at
    full PWM in idle, for ever."""
    params = ControllerParams.model_validate(
        {"geometry": {"invert_encoder_left": True}})  # the controller reads it negated
    step = Tune("left", "step", 8.0, 255, 3.0, 0.0)
    sim = simulate(step, params=params, extra_ticks=30)
    assert sim.trace.end.startswith("tune_aborted")
    assert "against its target 8.0 rad/s: a motor or encoder wired backwards?" in sim.trace.end
    ended = next(k for k, o in enumerate(sim.outputs) if o.tune is None)
    assert ended <= 5  # within half a second
    assert all(o.pwm_left == 0 and o.mode == "stop" for o in sim.outputs[ended:])
    assert abs(sim.final.left.speed) < 0.5  # coasted to rest


def _alive_ticks(ctl: Controller, ticks: range, alive_at: set[int]) -> list[TickOutput]:
    """Ticks at rest (the counts do not move); ``alive_at``: ticks with a keep-alive."""
    return [ctl.tick(TickInput(k * T, Telemetry(k * 100_000, 0, 0), True,
                               (TuneAlive(k * T),) if k in alive_at else ()))
            for k in ticks]


def test_an_experiment_whose_client_goes_silent_is_aborted_at_its_deadman() -> None:
    """No keep-alive for tune_deadman (1 s): the client was killed or cut off, and the
    experiment had driven the wheel for its whole duration (up to 60 s)."""
    ctl = Controller()
    first = ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (relay(duration=30.0),)))
    outs = [first, *_alive_ticks(ctl, range(1, 20), alive_at={1, 2, 3})]
    # the last keep-alive came at tick 3 (0.3 s): aborted at the first tick more than 1 s on
    assert kinds(outs, "tune_aborted") == [(14, "relay left: no keep-alive from its client "
                                                "for 1.0 s")]
    assert [o.mode for o in outs] == ["tuning"] * 14 + ["stop"] * 6  # PWM 0 held after it
    assert all(o.pwm_left == o.pwm_right == 0 for o in outs[14:])


def test_keep_alives_carry_an_experiment_to_its_duration_and_change_nothing_after() -> None:
    ctl = Controller(ControllerParams(tune_deadman=0.5))
    first = ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (relay(duration=3.0),)))
    outs = [first, *_alive_ticks(ctl, range(1, 40), alive_at=set(range(1, 40, 4)))]
    assert kinds(outs, "tune_done") == [(30, "relay left: duration 3.0 s reached")]
    assert not kinds(outs, "tune_aborted")
    assert [e for o in outs[31:] for e in o.events] == []  # a late keep-alive is no news
    assert {o.mode for o in outs[30:]} == {"stop"}


def test_a_keep_alive_starts_nothing_and_a_non_finite_one_is_rejected() -> None:
    ctl = Controller()
    ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True))
    out = ctl.tick(TickInput(0.1, Telemetry(100_000, 0, 0), True, (TuneAlive(0.1),)))
    assert out.mode == "idle" and out.events == ()
    out = ctl.tick(TickInput(0.2, Telemetry(200_000, 0, 0), True, (TuneAlive(math.nan),)))
    assert [e.kind for e in out.events] == ["rejected"] and "tune/alive" in out.events[0].detail


def test_the_deadman_runs_on_across_a_restore_and_reads_older_states() -> None:
    def run(restore_at: int | None, legacy: bool = False) -> list[TickOutput]:
        ctl = Controller()
        outs = [ctl.tick(TickInput(0.0, Telemetry(0, 0, 0), True, (relay(duration=30.0),)))]
        for k in range(1, 25):
            if k == restore_at:
                saved = json.loads(json.dumps(ctl.export_state()))
                if legacy:  # a state logged before the keep-alive: its start stands in
                    assert saved["tune"].pop("alive") == 0.5
                ctl = Controller.restore(ctl.params, saved)
            outs += _alive_ticks(ctl, range(k, k + 1), alive_at={5})
        return outs

    whole = run(None)
    assert kinds(whole, "tune_aborted")[0][0] == 16  # 0.5 s + 1 s, the first tick beyond
    assert [o.to_dict() for o in run(9)] == [o.to_dict() for o in whole]
    assert kinds(run(9, legacy=True), "tune_aborted")[0][0] == 11  # 1 s after the start


@pytest.mark.parametrize("value", [0.4, 10.5, math.inf])
def test_the_experiment_deadman_has_a_physical_range(value: float) -> None:
    with pytest.raises(ValueError, match="tune_deadman"):
        ControllerParams(tune_deadman=value)
