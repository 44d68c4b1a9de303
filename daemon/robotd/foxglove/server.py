"""The live Foxglove WebSocket server (foxglove-sdk): the robot watched and driven from Foxglove.

Out: every tick's snapshot as ``/tf`` (foxglove.FrameTransforms), ``/pose``, ``/scene``
(protobuf, the SDK's well-known types), ``/odom``, ``/wheels``, ``/status``, ``/events`` (JSON
under the same schema names as the MCAP log) and the daemon's log lines as ``/log``. A channel
nobody subscribed to costs one ``has_sinks()`` call; a slow client loses its oldest messages
inside the SDK (``backlog``), never a tick.

In: a client's ``/cmd_vel`` (Twist), ``/goal_pose`` (PoseStamped), ``/goal_point``
(PointStamped), parameter sets and the ``stop`` / ``estop`` / ``release`` services, all through
the daemon's :class:`~robotd.commands.CommandPort` as source ``foxglove``. The SDK calls back on
its own threads: everything is handed to the loop (:mod:`robotd.foxglove.handover`), and no
callback waits for it (a parameter set is answered with the values it will have, checked on the
SDK's thread as the command port checks them). The SDK checks neither the
encoding nor the schema of what a client publishes, so :mod:`robotd.foxglove.inputs` does, and
every refusal is an event (``rejected``, source foxglove) plus a status message to the clients
that names the client (the SDK's status messages go to every client).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import foxglove
from foxglove import (
    Capability,
    Parameter,
    ParameterType,
    Schema,
    Service,
    ServiceRequest,
    StatusLevel,
)
from foxglove.channels import (
    FrameTransformsChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)

from robotd.commands import owes_stop
from robotd.config_change import merge_controller_change
from robotd.foxglove import inputs, params, scene
from robotd.foxglove.callbacks import (
    Advertised,
    Call,
    Data,
    Item,
    Listener,
    LogHandler,
    ParameterSet,
    Refusal,
    ServiceRefused,
    Unadvertised,
    service_reason,
    service_schema,
)
from robotd.foxglove.handover import Handover
from robotd.frontends import FrontEndContext, FrontEndError
from robotd.listen import is_loopback
from robotd.log_rate import LIBRARY_LOG_RATE
from robotd.logs.schemas import log_schemas
from robotd.messages import PayloadError

if TYPE_CHECKING:
    from robotd.commands import CommandPort
    from robotd.config import Settings
    from robotd.core.params import Geometry
    from robotd.snapshot import Snapshot

SOURCE = "foxglove"
QUEUE_LIMIT = 512
"""Client messages waiting for the loop; beyond this they are dropped (and announced)."""
STATUS_PER_SECOND = 5
"""Refusal status messages per client, key and second (the rest are only counted)."""
JSON_TOPICS = ("/odom", "/wheels", "/status", "/events")
LIVE_ONLY = frozenset({"/scene", "/pose"})
"""Served but not logged (a 200-pose trail at 10 Hz would be ~12 MB of log an hour; ``/pose``
is ``/tf``'s pose again, which the log has)."""


@dataclass(slots=True)
class _ClientTopic:
    topic: str
    kind: inputs.Kind | None
    error: str | None


class FoxgloveBridge:
    """The server, its channels and the output adapter (``on_tick``/``on_status``/``on_event``
    come on the loop)."""

    def __init__(self, settings: Settings, commands: CommandPort,
                 loop: asyncio.AbstractEventLoop, log: logging.Logger) -> None:
        cfg = settings.foxglove
        self.cfg = cfg
        self.commands = commands
        self.loop = loop
        self.log = log
        # Off unless asked for, loopback too: the protocol has no authentication and the SDK
        # cannot check a browser's Origin, so any web page in a browser that reaches the
        # server (on the robot, or through an SSH tunnel) could drive and release.
        self.control = cfg.allow_control
        self.body = self._body(settings.controller.geometry)
        self.scene_state = scene.Scene(self.body, cfg.trail)
        self._pose = (0.0, 0.0, 0.0)
        self._topics: dict[tuple[int, int], _ClientTopic] = {}
        # Clients whose commands moved the robot since their last stop: when the cmd_vel
        # stream last took a cmd_vel (time.monotonic), or None for a goal (no deadman), and
        # the port's motion count after it (anyone's command since took the robot over).
        self._moved: dict[int, tuple[float | None, int]] = {}
        self._told: dict[tuple[int, str], list[float]] = {}
        # Read by the SDK's threads, replaced whole on the loop: never mutated in place.
        self._live_params = commands.live_params()
        self._params = params.flatten(self._live_params)
        self._params_unsent = False  # changed or refused since the parameters were sent
        self.handover: Handover[Item] = Handover(loop, self._on_items, QUEUE_LIMIT)
        self.context = foxglove.Context()
        self.tf = FrameTransformsChannel("/tf", context=self.context)
        self.pose = PoseInFrameChannel("/pose", context=self.context)
        self.scene = SceneUpdateChannel("/scene", context=self.context)
        self.log_channel = LogChannel("/log", context=self.context)
        named = log_schemas()
        self.json: dict[str, foxglove.Channel] = {}
        for topic in JSON_TOPICS:
            name, schema = named[topic]
            self.json[topic] = foxglove.Channel(
                topic, message_encoding="json", context=self.context,
                schema=Schema(name=name, encoding="jsonschema",
                              data=json.dumps(schema).encode()))
        self._log_handler = LogHandler(self.log_channel)
        self._log_handler.addFilter(LIBRARY_LOG_RATE)
        self.server: foxglove.WebSocketServer | None = None
        self.dropped_reported = 0

    def _body(self, geo: Geometry) -> scene.Body:
        return scene.Body(geo.radius, geo.track, self.cfg.body_length,
                          geo.counts_per_rev_left, geo.counts_per_rev_right)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> int:
        """Bind and serve; the port actually bound. FrontEndError if it cannot."""
        cfg = self.cfg
        caps = [Capability.Parameters]
        services: list[Service] = []
        if self.control:
            caps += [Capability.ClientPublish, Capability.Services]
            services = [Service(name, schema=service_schema(name), handler=self.call)
                        for name in ("stop", "estop", "release")]
        try:
            self.server = foxglove.start_server(
                name="robotd", host=cfg.host, port=cfg.port, capabilities=caps,
                server_listener=Listener(self), supported_encodings=["json"],
                services=services, context=self.context,
                message_backlog_size=cfg.backlog)
        except Exception as exc:  # the SDK raises RuntimeError-like errors from its runtime
            raise FrontEndError(f"foxglove: cannot listen on {cfg.listen}: {exc}") from None
        logging.getLogger().addHandler(self._log_handler)
        port = self.server.port
        self.log.info("foxglove: listening on ws://%s:%d (control %s)", cfg.host, port,
                      "on" if self.control else "off")
        if not is_loopback(cfg.host):
            self.log.warning(
                "foxglove: listening beyond loopback (%s): the Foxglove protocol has no "
                "authentication, anyone who reaches this port sees the robot%s; prefer an SSH "
                "tunnel to 127.0.0.1", cfg.host,
                " and can drive it (allow_control)" if self.control else "")
        return port

    def close(self) -> None:
        logging.getLogger().removeHandler(self._log_handler)
        self.handover.close()
        if self.server is not None:
            self.server.stop()
            self.server = None

    # ------------------------------------------------------------------ output adapter (loop)

    def on_tick(self, snap: Snapshot) -> None:
        self.send_parameters()
        out = snap.output
        x, y, theta = out.x, out.y, out.theta
        self._pose = (x, y, theta)
        self.scene_state.add_pose(x, y)
        ns = snap.stamp_ns
        if self.tf.has_sinks():
            self.tf.log(scene.transforms(ns, x, y, theta, out.left.counts, out.right.counts,
                                         self.body), log_time=ns)
        if self.pose.has_sinks():
            self.pose.log(scene.pose_in_frame(ns, x, y, theta), log_time=ns)
        for topic, payload in (("/odom", snap.odom), ("/wheels", snap.wheels)):
            channel = self.json[topic]
            if channel.has_sinks():
                channel.log(json.dumps(payload).encode(), log_time=ns)
        if self.scene.has_sinks():
            goal = out.goal
            truth = snap.truth
            update = self.scene_state.update(
                ns, snap.tick, None if goal is None else (goal.x, goal.y, goal.theta),
                None if truth is None else (truth.x, truth.y, truth.theta))
            if update is not None:
                self.scene.log(update, log_time=ns)

    def send_parameters(self) -> None:
        """The parameters to every client, if changed or refused since: once a tick at most.
        Sent per change or refusal, a client's flood of sets had re-sent every parameter to
        every client thousands of times, holding the loop."""
        if self._params_unsent and self.server is not None:
            self._params_unsent = False
            self.server.publish_parameter_values(self.parameters(list(self._params)))

    def on_status(self, status: dict[str, Any]) -> None:
        self._log_json("/status", status)
        dropped = self.handover.dropped
        if dropped > self.dropped_reported:
            self.commands.reject(SOURCE, "messages",
                                 f"{dropped - self.dropped_reported} client messages dropped: "
                                 f"more than {QUEUE_LIMIT} waiting")
            self.dropped_reported = dropped

    def on_event(self, event: dict[str, Any]) -> None:
        self._log_json("/events", event)
        if event.get("kind") == "config_changed":
            self._live_params = self.commands.live_params()
            self._params = params.flatten(self._live_params)
            # /tf's wheel offsets and angles and the drawn robot follow a new geometry
            self.body = self.scene_state.body = self._body(self._live_params.geometry)
            self._params_unsent = True

    def _log_json(self, topic: str, payload: dict[str, Any]) -> None:
        channel = self.json[topic]
        if channel.has_sinks():
            channel.log(json.dumps(payload).encode(), log_time=time.time_ns())

    # ------------------------------------------------------------------ client input (loop)

    def _on_items(self, items: list[Item]) -> None:
        for item in items:
            try:
                self._handle(item)
            except Exception:  # one bad item must not stop the others or the loop
                self.log.exception("foxglove: handling %r failed", item)

    def _handle(self, item: Item) -> None:
        if isinstance(item, Data):
            self._on_data(item)
        elif isinstance(item, Advertised):
            self._on_advertise(item)
        elif isinstance(item, Unadvertised):
            # The SDK unadvertises every channel of a client that disconnects, a vanished
            # one too: a goal it sent had run on with nobody watching.
            entry = self._topics.pop((item.client, item.channel), None)
            if entry is not None and entry.kind is not None:
                self._stop_if_owed(item.client)
        elif isinstance(item, Call):
            self._on_call(item)
        elif isinstance(item, ParameterSet):
            self._on_parameter_set(item)
        else:
            self._refuse(item.client, item.key, item.text)

    def _on_advertise(self, item: Advertised) -> None:
        error = None
        kind: inputs.Kind | None = None
        if not self.control:
            error = "control is off ([foxglove] allow_control)"
        else:
            try:
                kind = inputs.check_channel(item.topic, item.encoding, item.schema_name)
            except PayloadError as exc:
                error = str(exc)
        self._topics[(item.client, item.channel)] = _ClientTopic(item.topic, kind, error)
        if error is not None:
            self._refuse(item.client, "advertise", f"channel {item.channel}: {error}")

    def _on_data(self, item: Data) -> None:
        entry = self._topics.get((item.client, item.channel))
        if entry is None:
            self._refuse(item.client, "message", f"channel {item.channel} was not advertised")
            return
        if entry.kind is None:  # keyed "message": a client's own topic names never become
            # counters in the status or buckets of the event limiter
            self._refuse(item.client, "message",
                         f"channel {item.channel} was refused: {entry.error}")
            return
        key = entry.topic  # one of inputs.CONTROL_TOPICS
        if item.data is None:
            self._refuse(item.client, key, f"message too large: {item.size} bytes > "
                                           f"{inputs.MAX_MESSAGE_BYTES}")
            return
        try:
            if entry.kind == "twist":
                vel = inputs.parse_twist(item.data)
                verdict = self.commands.cmd_vel(SOURCE, vel.linear, vel.angular)
            else:
                parse = (inputs.parse_pose_stamped if entry.kind == "pose"
                         else inputs.parse_point_stamped)
                goal = parse(item.data, self._pose)
                verdict = self.commands.goal(SOURCE, goal.x, goal.y, goal.theta)
        except PayloadError as exc:
            self._refuse(item.client, key, str(exc))
            return
        if not verdict.accepted:  # the port counted and announced it
            self._tell(item.client, key, verdict.reason or "refused")
        elif entry.kind == "twist":
            self._moved[item.client] = (time.monotonic(), self.commands.motion_count)
        else:
            self._moved[item.client] = (None, self.commands.motion_count)

    def _stop_if_owed(self, client: int) -> None:
        """The stop a client whose control channel went away owes the robot, once."""
        if client not in self._moved:
            return
        since, own = self._moved.pop(client)
        if owes_stop(since, time.monotonic(), self.commands.live_params().cmd_timeout,
                     own=own, latest=self.commands.motion_count):
            self.commands.stop(SOURCE)

    def _on_call(self, item: Call) -> None:
        if item.service in ("stop", "estop"):
            self._moved.pop(item.client, None)
        if item.service == "stop":
            self.commands.stop(SOURCE)
        elif item.service == "estop":
            self.commands.estop(SOURCE, item.reason or f"foxglove client {item.client}")
        else:
            self.commands.release(SOURCE, item.reason or f"foxglove client {item.client}")

    def _on_parameter_set(self, item: ParameterSet) -> None:
        try:  # the port checks it again against what is live now, announces and applies it
            self.commands.propose_config(SOURCE, item.change, lambda _reply, _error: None)
        except PayloadError as exc:  # announced by the port (config_rejected)
            self._tell(item.client, "parameters", str(exc))
            self._params_unsent = True  # the client was answered otherwise: set it right

    def _refuse(self, client: int, key: str, text: str) -> None:
        self.commands.reject(SOURCE, key, f"client {client}: {text}")
        self._tell(client, key, text)

    def _tell(self, client: int, key: str, text: str) -> None:
        """A status message naming the client (it goes to every client), rate-limited."""
        now = time.monotonic()
        if len(self._told) > 256:  # clients come and go: forget the quiet ones
            self._told = {k: v for k, v in self._told.items() if v and now - v[-1] < 1.0}
        recent = [t for t in self._told.get((client, key), ()) if now - t < 1.0]
        self._told[(client, key)] = recent
        if len(recent) >= STATUS_PER_SECOND or self.server is None:
            return
        recent.append(now)
        self.server.publish_status(f"client {client}: {key}: {text}", StatusLevel.Error,
                                   id=f"robotd/client-{client}/{key}")

    # ------------------------------------------------------------------ SDK threads

    def parameters(self, names: list[str]) -> list[Parameter]:
        current = self._params
        wanted = names or list(current)
        return [_parameter(n, current[n]) for n in wanted if n in current]

    def set_parameters(self, client: int, updates: list[Parameter]) -> list[Parameter]:
        names = [p.name for p in updates]
        try:
            if not self.control:
                raise PayloadError("control is off ([foxglove] allow_control)")
            change = params.change_from(self._params, [(p.name, p.get_value()) for p in updates])
        except PayloadError as exc:
            # bounded: a client sending bad sets in a loop had grown the never-drop path
            # and crowded out other clients' cmd_vel (a dropped one is counted, announced)
            self.handover.put(Refusal(client, "parameters", str(exc)))
            return self.parameters(names)
        # Answered at once: waiting here for the loop held an SDK thread up to a tick, or
        # seconds, and a client setting parameters in a loop starved another's e-stop call.
        if not self.handover.put(ParameterSet(client, change)):  # dropped and announced
            return self.parameters(names)
        try:
            merged = merge_controller_change(self._live_params, change["controller"])
        except PayloadError:  # the loop's check refuses it too, and tells the client why
            return self.parameters(names)
        will = params.flatten(merged)
        return [_parameter(n, will[n]) for n in names if n in will]

    def call(self, request: ServiceRequest) -> bytes:
        name, client = request.service_name, request.client_id
        reason = None
        try:
            reason = service_reason(request)
        except PayloadError as exc:
            if name == "release":  # a stop or an e-stop is never refused over its payload
                self.handover.put(Refusal(client, "release", str(exc)))
                raise ServiceRefused(f"release: {exc}") from None
        self.handover.put_always(Call(client, name, reason))
        return json.dumps({"service": name, "accepted": True}).encode()


def _parameter(name: str, value: params.Scalar) -> Parameter:
    if isinstance(value, float):
        return Parameter(name, value=value, type=ParameterType.Float64)
    return Parameter(name, value=value)


async def run(ctx: FrontEndContext) -> None:
    """The front-end task: serve until cancelled."""
    bridge = FoxgloveBridge(ctx.settings, ctx.commands, ctx.loop, ctx.log)
    bridge.start()
    ctx.add_output(bridge)
    try:
        await asyncio.Event().wait()
    finally:
        ctx.remove_output(bridge)
        bridge.close()


