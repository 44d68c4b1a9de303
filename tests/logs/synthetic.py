"""A realistic payload mix, as the daemon logs it at 10 Hz, with simulated time.

Shapes follow robotd.messages (Odom, Wheels, Status, Event) and the serial/controller topics.
The robot drives a gentle arc; PID terms and PWM move the way a tuned wheel loop does.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from robotd import foxglove
from robotd.logs import STATE_TOPIC

T0_NS = 1_797_143_400_000_000_000  # 2026-12-13T06:30:00Z
PERIOD_NS = 100_000_000
RADIUS, TRACK, CPR = 0.033, 0.16, 1440

CONFIG: dict[str, Any] = {
    "name": "testbot",
    "period": 0.1,
    "robot": {"radius": RADIUS, "track": TRACK, "counts_per_rev": CPR},
    "controller": {"pid_left": {"kp": 40.0, "ki": 200.0, "kd": 0.0}},
}
METADATA: dict[str, Any] = {"name": "testbot", "config": CONFIG}


def _wheel(k: int, side: str, target: float) -> dict[str, Any]:
    lag = 1.0 - math.exp(-k / 5.0)
    measured = target * lag + 0.05 * math.sin(0.7 * k + (side == "left"))
    err = target - measured
    p, i, d = 40.0 * err, 20.0 * target * lag, 0.0
    pwm = max(-255, min(255, round(p + i)))
    counts = round(k * 0.1 * target * CPR / (2 * math.pi))
    return {
        "counts": counts, "target": target, "measured": measured, "p": p, "i": i, "d": d,
        "ff": 0.0, "pwm": pwm, "saturated": abs(p + i) > 255,
    }


def tick_messages(k: int) -> Iterator[tuple[str, dict[str, Any], int]]:
    """(topic, payload, log_time_ns) of control tick k."""
    t_ns = T0_NS + k * PERIOD_NS
    stamp = t_ns / 1e9
    v, w = 0.2, 0.3 if k < 300 else -0.3
    theta = math.remainder(0.3 * k * 0.1, 2 * math.pi)
    x, y = math.sin(0.03 * k) / 0.3 * 0.2, (1 - math.cos(0.03 * k)) / 0.3 * 0.2
    wl, wr = (v - w * TRACK / 2) / RADIUS, (v + w * TRACK / 2) / RADIUS
    left, right = _wheel(k, "left", wl), _wheel(k, "right", wr)
    yield "/control/input", {
        "now": stamp, "tick": k,
        "telemetry": {"mcu_us": 1_000_000 + k * 100_000, "left": left["counts"],
                      "right": right["counts"], "flags": 0},
        "cmd_vel": {"linear": v, "angular": w, "age": 0.05},
        "goal": None, "stop": False,
        "serial": [{"seq": k % 256, "mcu_us": 1_000_000 + k * 100_000 + (k % 7),
                    "left": left["counts"], "right": right["counts"], "flags": 0}],
    }, t_ns
    yield "/odom", {
        "stamp": stamp, "frame_id": "odom", "child_frame_id": "base_link", "x": x, "y": y,
        "theta": theta, "v": v * 0.98, "w": w * 0.97, "v_cmd": v, "w_cmd": w,
        "mode": "velocity", "tick": k,
    }, t_ns
    yield "/wheels", {"stamp": stamp, "tick": k, "left": left, "right": right}, t_ns
    yield "/serial/motor", {"left": left["pwm"], "right": right["pwm"]}, t_ns
    yield "/tf", foxglove.frame_transform(t_ns, x, y, theta), t_ns
    if k % 2 == 0:  # teleop resends cmd_vel at 5 Hz
        yield "/cmd_vel", {"linear": v, "angular": w}, t_ns
    if k % 10 == 0:
        yield "/status", {
            "stamp": stamp, "name": "testbot", "version": "0.1.0", "uptime": k * 0.1,
            "mode": "velocity",
            "link": {"state": "up", "port": "/dev/ttyACM0", "firmware": "robot_base 1.0",
                     "detail": {"frames_in": k, "crc_errors": 0, "reconnects": 0}},
            "loop": {"period": 0.1, "ticks": k, "late": 0, "missed": 0,
                     "lateness": {"p50_ms": 0.4, "p99_ms": 1.9, "max_ms": 3.1},
                     "work": {"p50_ms": 0.3, "p99_ms": 0.8, "max_ms": 1.2}},
            "errors": {"rejected": {}, "faults": 0},
            "log": {"state": "ok", "written": k * 9, "dropped": 0},
            "goal": None,
        }, t_ns
    if k % 50 == 0:
        yield "/events", {"stamp": stamp, "kind": "limited", "text": "cmd_vel limited",
                          "key": "cmd_vel", "data": None}, t_ns
        yield "/log", foxglove.log_message(t_ns, foxglove.LogLevel.INFO, f"tick {k}",
                                           "robotd.service", "service.py", 120), t_ns


def run_messages(ticks: int) -> Iterator[tuple[str, dict[str, Any], int]]:
    for k in range(ticks):
        yield from tick_messages(k)


def topic_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """Topic -> (schema name, JSON schema) for the robotd models, as the daemon passes them."""
    from robotd.contract import log_schemas

    return log_schemas()


def _as_older_daemons_logged(out: Any) -> dict[str, Any]:
    """/control/output of a daemon before events named their command (written here apart from
    recompute's own reading of it, so that a test can catch that reading going wrong)."""
    plain: dict[str, Any] = out.to_dict()
    plain["events"] = [{k: v for k, v in e.items() if k != "command"} for e in plain["events"]]
    return plain


def controller_run(
    ticks: int, params: Any = None, *, state_every: int | None = None, legacy: bool = False,
) -> Iterator[tuple[str, dict[str, Any], int]]:
    """A run of the real core Controller against a toy motor plant, logged the way the daemon
    logs it: a /control/state record (tick, params, Controller.export_state()) before tick 1
    and, with `state_every`, before every such number of ticks (where the daemon would rotate);
    then per tick /control/input, /odom, /wheels, /tf (robotd.logs.records), and /status at
    1 Hz; `legacy`: as older daemons did (/serial/motor, /control/output, full precision, /pose).
    Ticks count from 1, like the daemon's."""
    from robotd.core.controller import CmdVel, Controller, Goal, Telemetry, TickInput
    from robotd.logs import records
    from robotd.snapshot import odom_payload, wheels_payload

    controller = Controller(params)
    g = controller.params.geometry
    speed = [0.0, 0.0]  # rad/s of each wheel
    counts = [0.0, 0.0]
    pwm = (0, 0)
    for k in range(1, ticks + 1):
        t_ns = T0_NS + k * PERIOD_NS
        now = 5000.0 + k * 0.1
        if k == 1 or (state_every and (k - 1) % state_every == 0):
            yield STATE_TOPIC, {
                "tick": k, "params": controller.params.model_dump(mode="json"),
                "state": controller.export_state(),
            }, t_ns - 1000
        for side in (0, 1):  # first-order motor with a deadband, 0.1 s steps
            drive = 0.0 if abs(pwm[side]) < 20 else (abs(pwm[side]) - 20) * 0.1
            drive = math.copysign(drive, pwm[side])
            speed[side] += (drive - speed[side]) * 0.4
            counts[side] += speed[side] * 0.1 * g.counts_per_rev_left / (2 * math.pi)
        commands: list[Any] = []
        if k < 60 and k % 2 == 0:
            commands.append(CmdVel(0.15, 0.4, now - 0.01))
        if k == 70:
            commands.append(Goal(0.2, 0.3, None, now - 0.02))
        inp = TickInput(
            now=now,
            telemetry=Telemetry(100_000 * k + (k % 3), round(counts[0]), round(counts[1])),
            commands=tuple(commands),
        )
        out = controller.tick(inp)
        pwm = (out.pwm_left, out.pwm_right)
        # the daemon's order: the motor command goes out (and is logged) first
        stamp = t_ns / 1e9
        if legacy:  # what older daemons logged: /serial/motor, full precision, /control/output
            yield "/serial/motor", {"seq": k % 256, "left": out.pwm_left,
                                    "right": out.pwm_right}, t_ns
            yield "/control/input", {"tick": k, **inp.to_dict()}, t_ns
            yield "/control/output", _as_older_daemons_logged(out), t_ns
            yield "/odom", odom_payload(stamp, k, out), t_ns
            yield "/wheels", wheels_payload(stamp, k, out), t_ns
            yield "/tf", foxglove.frame_transform(t_ns, out.x, out.y, out.theta), t_ns
            yield "/pose", foxglove.pose_in_frame(t_ns, out.x, out.y, out.theta), t_ns
        else:
            yield "/control/input", records.control_input(k, inp.to_dict(), (), k % 256), t_ns
            yield "/odom", records.odom_record(odom_payload(stamp, k, out)), t_ns
            yield "/wheels", records.wheels_record(wheels_payload(stamp, k, out)), t_ns
            yield "/tf", records.tf_record(t_ns, out.x, out.y, out.theta), t_ns
        if k % 10 == 0:
            yield "/status", {"stamp": t_ns / 1e9, "name": "testbot", "mode": out.mode,
                              "uptime": k * 0.1}, t_ns


def controller_metadata(params: Any = None) -> dict[str, Any]:
    from robotd.core.params import ControllerParams

    p = params if params is not None else ControllerParams()
    return {"name": "testbot", "config": {"name": "testbot", "controller": p.model_dump(
        mode="json")}}


def write_run(directory: Path, messages: Iterable[tuple[str, dict[str, Any], int]],
              metadata: dict[str, Any], **sink_options: Any) -> list[Path]:
    """Log `messages` through a real McapLogSink the way the daemon does: the first
    /control/state record opens the first file, each later one rotates to a new file.
    -> the files, in order."""
    from robotd.logs.sink import McapLogSink

    directory.mkdir(parents=True, exist_ok=True)
    sink = McapLogSink(directory, schemas=topic_schemas(), metadata=metadata, fsync=False,
                       **sink_options)
    started = False
    for topic, payload, t in messages:
        if not started:
            first = [(topic, payload, t)] if topic == STATE_TOPIC else []
            sink.start(first=first)
            started = True
            if first:
                continue
        if topic == STATE_TOPIC:
            sink.rotate([(topic, payload, t)])
        else:
            sink.log(topic, payload, t)
    if not started:
        sink.start()
    sink.close()
    assert sink.status()["dropped"] == 0
    return sorted(directory.glob("*.mcap"), key=lambda p: p.stat().st_mtime_ns)
