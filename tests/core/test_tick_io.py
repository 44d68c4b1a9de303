"""TickOutput.to_dict gives exactly what the log gives back (recompute compares without JSON)."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.core.controller import CmdVel, Controller, Goal, Stop, Telemetry, TickInput
from robotd.core.tick_io import TickOutput, WheelOutput


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-400, 400),
            st.integers(-400, 400),
            st.sampled_from(["cmd", "goal", "stop", "none"]),
            st.floats(-0.5, 0.5),
        ),
        min_size=1,
        max_size=25,
    )
)
def test_to_dict_is_its_own_json_round_trip(steps: list[tuple[int, int, str, float]]) -> None:
    controller = Controller()
    left = right = 0
    for k, (dl, dr, kind, value) in enumerate(steps):
        left, right = left + dl, right + dr
        now = k * 0.1
        command = {
            "cmd": (CmdVel(value, -value, now),),
            "goal": (Goal(value, value, None, now),),
            "stop": (Stop(now),),
            "none": (),
        }[kind]
        out = controller.tick(
            TickInput(now=now, telemetry=Telemetry(k * 100_000, left, right), commands=command)
        )
        plain = out.to_dict()
        assert json.loads(json.dumps(plain)) == plain
        # every field by name, in declaration order: the log's document
        assert list(plain) == list(TickOutput._fields)
        assert list(plain["left"]) == list(WheelOutput._fields)
        assert plain["left"] == out.left._asdict() and plain["dt"] == out.dt
        assert isinstance(plain["events"], list) and isinstance(plain["left"], dict)


def test_commands_must_be_commands() -> None:
    # A record is a tuple: one command passed alone would have become a tuple of its fields
    with pytest.raises(ValueError, match="commands must hold commands"):
        TickInput(now=1.0, commands=CmdVel(0.1, 0.0, 1.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="commands must hold commands"):
        TickInput(now=1.0, commands=(("cmd_vel", 0.1),))  # type: ignore[arg-type]
    assert TickInput(now=1.0, commands=[Stop(1.0)]).commands == (Stop(1.0),)


def test_a_tick_input_with_every_kind_of_command_reads_back_as_logged() -> None:
    from robotd.core.controller import Tune, TuneAlive

    commands = (CmdVel(0.1, 0.0, 1.0), Goal(1.0, 2.0, None, 1.01), Stop(1.02),
                Tune("left", "step", 8.0, 200, 3.0, 1.03), TuneAlive(1.04))
    inp = TickInput(now=1.1, commands=commands)
    logged = json.loads(json.dumps(inp.to_dict()))
    assert [c["kind"] for c in logged["commands"]] == [
        "cmd_vel", "goal", "stop", "tune", "tune/alive"]
    back = TickInput.from_dict(logged).commands
    assert [(type(c), c) for c in back] == [(type(c), c) for c in commands]
