"""The 3D view's messages, decoded with Foxglove's own protobuf definitions."""

from __future__ import annotations

import math

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from robotd.foxglove import scene

BODY = scene.Body(radius=0.033, track=0.16, length=0.2, counts_per_rev_left=374,
                  counts_per_rev_right=374)


def pitch(q: object) -> float:
    return 2.0 * math.atan2(q.y, q.w)  # type: ignore[attr-defined]


def test_transforms_put_base_link_in_odom_and_turn_the_wheels() -> None:
    # A quarter revolution forward on the left, half a revolution backward on the right.
    msg = FrameTransforms.FromString(
        scene.transforms(1_500_000_000, 1.0, 2.0, math.pi / 2, 374 // 4, -187, BODY).encode())
    tf = {t.child_frame_id: t for t in msg.transforms}
    base = tf["base_link"]
    assert base.parent_frame_id == "odom"
    assert (base.timestamp.seconds, base.timestamp.nanos) == (1, 500_000_000)
    assert (base.translation.x, base.translation.y) == (1.0, 2.0)
    assert 2 * math.atan2(base.rotation.z, base.rotation.w) == pytest.approx(math.pi / 2)
    left, right = tf["left_wheel"], tf["right_wheel"]
    assert left.parent_frame_id == right.parent_frame_id == "base_link"
    assert left.translation.y == pytest.approx(0.08) and right.translation.y == pytest.approx(-0.08)
    assert left.translation.z == pytest.approx(0.033)
    assert pitch(left.rotation) == pytest.approx(2 * math.pi * 93 / 374)
    assert pitch(right.rotation) % (2 * math.pi) == pytest.approx(math.pi)


def full_scene(trail: scene.Trail, goal: scene.GoalKey,
               truth: tuple[float, float, float] | None) -> SceneUpdate:
    update = scene.scene_update(10**9, BODY, robot=True, trail=trail, goal=goal,
                                send_goal=True, truth=truth)
    assert update is not None
    return SceneUpdate.FromString(update.encode())


def test_scene_has_robot_to_size_goal_trail_and_ghost() -> None:
    trail = scene.Trail(length=5, spacing=0.01)
    for i in range(20):
        trail.add(0.005 * i, 0.0)  # every other pose is closer than the spacing
    assert len(trail) == 5
    msg = full_scene(trail, (1.0, 0.5, 0.3), (0.1, 0.0, 0.0))
    ents = {e.id: e for e in msg.entities}
    assert set(ents) == {"robot", "left_wheel", "right_wheel", "goal", "trail", "truth"}
    body = ents["robot"].cubes[0]
    assert ents["robot"].frame_id == "base_link" and ents["robot"].frame_locked
    assert (body.size.x, body.size.y) == (pytest.approx(0.2), pytest.approx(0.16 - 0.025))
    wheel = ents["left_wheel"].cylinders[0]
    assert ents["left_wheel"].frame_id == "left_wheel"
    assert wheel.size.x == pytest.approx(0.066)
    arrow = ents["goal"].arrows[0]
    assert (arrow.pose.position.x, arrow.pose.position.y) == (1.0, 0.5)
    assert len(ents["trail"].lines[0].points) == 5
    assert ents["trail"].lines[0].points[-1].x == pytest.approx(0.095)
    ghost = ents["truth"]
    assert ghost.frame_id == "odom" and ghost.cubes[0].color.a < 1.0
    assert ghost.cubes[0].pose.position.x == pytest.approx(0.1)
    assert not msg.deletions


def test_no_goal_deletes_the_arrow_and_a_point_goal_is_a_post() -> None:
    msg = full_scene(scene.Trail(10), None, None)
    assert [d.id for d in msg.deletions] == ["goal"]
    assert {e.id for e in msg.entities} == {"robot", "left_wheel", "right_wheel"}
    msg = full_scene(scene.Trail(10), (1.0, 0.0, None), None)
    assert next(e for e in msg.entities if e.id == "goal").cylinders


def ids(update: object) -> set[str]:
    if update is None:
        return set()
    msg = SceneUpdate.FromString(update.encode())  # type: ignore[attr-defined]
    return {e.id for e in msg.entities} | {f"-{d.id}" for d in msg.deletions}


def test_cadence_sends_what_changed_and_everything_once_a_second() -> None:
    state = scene.Scene(BODY, 50)
    state.add_pose(0.0, 0.0)
    sent = [ids(state.update(t, t, (1.0, 0.0, None) if t >= 3 else None, None))
            for t in range(21)]
    assert sent[0] == {"robot", "left_wheel", "right_wheel", "trail", "-goal"}
    assert sent[1] == sent[2] == set()  # nothing moved: nothing to send
    assert sent[3] == {"goal"}  # a new goal goes out at once
    assert sent[5] == {"trail"}
    assert sent[10] == sent[20] == {"robot", "left_wheel", "right_wheel", "trail", "goal"}
    ghost = ids(state.update(21, 21, (1.0, 0.0, None), (0.1, 0.0, 0.0)))
    assert ghost == {"truth"}  # the simulator's truth moves every tick
