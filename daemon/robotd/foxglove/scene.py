"""The live 3D view: transforms and the scene (robot, goal, trail, simulator truth) as
foxglove-sdk messages, built from one tick's snapshot.

Frames: ``odom`` (fixed) -> ``base_link`` (the odometry pose, on the ground between the
wheels) -> ``left_wheel`` / ``right_wheel`` (wheel centres, turning about their axle with the
wheel angle 2 pi counts / counts_per_rev). The robot is drawn to the configured geometry: body
between the wheels, wheels of the configured radius at +-track/2; each wheel carries a spoke so
its turning shows. Imports foxglove-sdk: loaded only by the live server.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    Vector3,
)

WHEEL_WIDTH = 0.025
BODY_HEIGHT = 0.05
GOAL_ARROW = 0.15
"""Length of the goal arrow, m."""

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
# Cylinders stand on z: a quarter turn about x lays the axle along y.
_AXLE = Quaternion(x=math.sqrt(0.5), y=0.0, z=0.0, w=math.sqrt(0.5))
_BODY = Color(r=0.2, g=0.45, b=0.85, a=1.0)
_WHEEL = Color(r=0.1, g=0.1, b=0.1, a=1.0)
_SPOKE = Color(r=0.95, g=0.8, b=0.1, a=1.0)
_GHOST = Color(r=0.3, g=0.9, b=0.3, a=0.35)
_GOAL = Color(r=0.95, g=0.3, b=0.2, a=1.0)
_TRAIL = Color(r=0.2, g=0.45, b=0.85, a=0.8)


def stamp(stamp_ns: int) -> Timestamp:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return Timestamp(sec, nsec)


def yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pitch(angle: float) -> Quaternion:
    return Quaternion(x=0.0, y=math.sin(angle / 2.0), z=0.0, w=math.cos(angle / 2.0))


def wheel_angle(counts: int, counts_per_rev: float) -> float:
    """Wheel rotation about its axle, rad (forward positive), wrapped to [0, 2 pi)."""
    return (2.0 * math.pi * counts / counts_per_rev) % (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class Body:
    """The robot's drawn size, from ``controller.geometry`` and ``[foxglove] body_length``."""

    radius: float
    track: float
    length: float
    counts_per_rev_left: float
    counts_per_rev_right: float

    @property
    def width(self) -> float:
        return max(self.track - WHEEL_WIDTH, WHEEL_WIDTH)


def transforms(stamp_ns: int, x: float, y: float, theta: float, left_counts: int,
               right_counts: int, body: Body) -> FrameTransforms:
    ts = stamp(stamp_ns)
    half = body.track / 2.0
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=ts, parent_frame_id="odom", child_frame_id="base_link",
                       translation=Vector3(x=x, y=y, z=0.0), rotation=yaw(theta)),
        FrameTransform(timestamp=ts, parent_frame_id="base_link", child_frame_id="left_wheel",
                       translation=Vector3(x=0.0, y=half, z=body.radius),
                       rotation=_pitch(wheel_angle(left_counts, body.counts_per_rev_left))),
        FrameTransform(timestamp=ts, parent_frame_id="base_link", child_frame_id="right_wheel",
                       translation=Vector3(x=0.0, y=-half, z=body.radius),
                       rotation=_pitch(wheel_angle(right_counts, body.counts_per_rev_right))),
    ])


def pose_in_frame(stamp_ns: int, x: float, y: float, theta: float) -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(stamp_ns), frame_id="odom",
                       pose=Pose(position=Vector3(x=x, y=y, z=0.0), orientation=yaw(theta)))


def _body_cube(body: Body, pose: Pose, color: Color) -> CubePrimitive:
    return CubePrimitive(pose=pose, size=Vector3(x=body.length, y=body.width, z=BODY_HEIGHT),
                         color=color)


def _wheel_cylinder(body: Body, pose: Pose, color: Color) -> CylinderPrimitive:
    d = 2.0 * body.radius
    return CylinderPrimitive(pose=pose, size=Vector3(x=d, y=d, z=WHEEL_WIDTH),
                             bottom_scale=1.0, top_scale=1.0, color=color)


def robot_entities(stamp_ns: int, body: Body) -> list[SceneEntity]:
    """The robot in its own frames: body in base_link, each wheel in its turning frame."""
    ts = stamp(stamp_ns)
    centre = Pose(position=Vector3(x=0.0, y=0.0, z=body.radius), orientation=_IDENTITY)
    out = [SceneEntity(timestamp=ts, frame_id="base_link", id="robot", frame_locked=True,
                       cubes=[_body_cube(body, centre, _BODY)])]
    axle = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_AXLE)
    spoke = CubePrimitive(
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY),
        size=Vector3(x=1.9 * body.radius, y=WHEEL_WIDTH * 1.1, z=0.2 * body.radius),
        color=_SPOKE)
    for frame in ("left_wheel", "right_wheel"):
        out.append(SceneEntity(timestamp=ts, frame_id=frame, id=frame, frame_locked=True,
                               cylinders=[_wheel_cylinder(body, axle, _WHEEL)], cubes=[spoke]))
    return out


def ghost_entity(stamp_ns: int, x: float, y: float, theta: float, body: Body) -> SceneEntity:
    """The simulator's true pose as a translucent robot in odom (odometry drift shows)."""
    c, s = math.cos(theta), math.sin(theta)
    half = body.track / 2.0
    q = yaw(theta)
    # The heading times the axle's quarter turn about x (Hamilton product, both factors known).
    hz, hw, a = math.sin(theta / 2.0), math.cos(theta / 2.0), math.sqrt(0.5)
    wheel_q = Quaternion(x=hw * a, y=hz * a, z=hz * a, w=hw * a)
    wheels = [
        _wheel_cylinder(body, Pose(position=Vector3(x=x - s * side, y=y + c * side,
                                                    z=body.radius), orientation=wheel_q),
                        _GHOST)
        for side in (half, -half)
    ]
    return SceneEntity(
        timestamp=stamp(stamp_ns), frame_id="odom", id="truth",
        cubes=[_body_cube(body, Pose(position=Vector3(x=x, y=y, z=body.radius),
                                     orientation=q), _GHOST)],
        cylinders=wheels)


def goal_entity(stamp_ns: int, x: float, y: float, theta: float | None) -> SceneEntity:
    """An arrow at the goal along its heading; a goal without heading is a post."""
    ts = stamp(stamp_ns)
    if theta is None:
        post = CylinderPrimitive(
            pose=Pose(position=Vector3(x=x, y=y, z=0.05), orientation=_IDENTITY),
            size=Vector3(x=0.03, y=0.03, z=0.1), bottom_scale=1.0, top_scale=1.0, color=_GOAL)
        return SceneEntity(timestamp=ts, frame_id="odom", id="goal", cylinders=[post])
    arrow = ArrowPrimitive(
        pose=Pose(position=Vector3(x=x, y=y, z=0.02), orientation=yaw(theta)),
        shaft_length=GOAL_ARROW * 0.7, shaft_diameter=0.015, head_length=GOAL_ARROW * 0.3,
        head_diameter=0.04, color=_GOAL)
    return SceneEntity(timestamp=ts, frame_id="odom", id="goal", arrows=[arrow])


class Trail:
    """The last poses (a new point once the robot has moved `spacing` m), as a line."""

    def __init__(self, length: int, spacing: float = 0.01) -> None:
        self._points: deque[Point3] = deque(maxlen=max(length, 1))
        self._spacing2 = spacing * spacing
        self._last: tuple[float, float] | None = None

    def add(self, x: float, y: float) -> None:
        last = self._last
        if last is not None and (x - last[0]) ** 2 + (y - last[1]) ** 2 < self._spacing2:
            return
        self._last = (x, y)
        self._points.append(Point3(x=x, y=y, z=0.005))

    def __len__(self) -> int:
        return len(self._points)

    def entity(self, stamp_ns: int) -> SceneEntity:
        line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.01,
                             points=list(self._points), color=_TRAIL)
        return SceneEntity(timestamp=stamp(stamp_ns), frame_id="odom", id="trail", lines=[line])


GoalKey = tuple[float, float, float | None] | None

FULL_EVERY = 10
"""Ticks between two complete scenes (robot, goal, trail): a client that subscribes late has
everything within a second."""
TRAIL_EVERY = 5
"""Ticks between two sends of the trail (it grows by a point every 1 cm)."""


def scene_update(stamp_ns: int, body: Body, *, robot: bool, trail: Trail | None,
                 goal: GoalKey, send_goal: bool,
                 truth: tuple[float, float, float] | None) -> SceneUpdate | None:
    """The parts of the scene given (None: nothing to send). Entities stay in the app until
    replaced or deleted, and the robot's are frame-locked (they follow /tf), so an update
    need only carry what changed."""
    entities = robot_entities(stamp_ns, body) if robot else []
    deletions = []
    if send_goal and goal is None:
        deletions.append(SceneEntityDeletion(timestamp=stamp(stamp_ns),
                                             type=SceneEntityDeletionType.MatchingId, id="goal"))
    elif send_goal and goal is not None:
        entities.append(goal_entity(stamp_ns, *goal))
    if trail is not None and len(trail):
        entities.append(trail.entity(stamp_ns))
    if truth is not None:
        entities.append(ghost_entity(stamp_ns, *truth, body))
    if not entities and not deletions:
        return None
    return SceneUpdate(deletions=deletions, entities=entities)


class Scene:
    """What of the scene goes out at each tick: the robot and the goal once a second and the
    goal whenever it changes, the trail twice a second, the simulator's truth every tick."""

    def __init__(self, body: Body, trail_length: int) -> None:
        self.body = body
        self.trail = Trail(trail_length)
        self._goal_sent: GoalKey | tuple[()] = ()  # () = never sent

    def add_pose(self, x: float, y: float) -> None:
        self.trail.add(x, y)

    def update(self, stamp_ns: int, tick: int, goal: GoalKey,
               truth: tuple[float, float, float] | None) -> SceneUpdate | None:
        full = tick % FULL_EVERY == 0
        send_goal = full or goal != self._goal_sent
        if send_goal:
            self._goal_sent = goal
        return scene_update(
            stamp_ns, self.body, robot=full,
            trail=self.trail if full or tick % TRAIL_EVERY == 0 else None,
            goal=goal, send_goal=send_goal, truth=truth)
