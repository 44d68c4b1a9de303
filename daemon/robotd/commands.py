"""The one port every front-end sends commands through (shell side of the inbox).

A front-end (the Zenoh bus, Foxglove, ROS 2, the web console) turns its wire format into calls
on :class:`CommandPort`, always on the asyncio loop thread. The port validates values (finite
numbers, the same rules for every source), stamps arrival times, records inputs in the log and
hands core commands to the pure :class:`robotd.inbox.Inbox`, which applies the latch, the
priorities and the caps. What the port refuses is answered: a :class:`Verdict`, a counter in
status and a rate-limited ``rejected`` event naming the source.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from pydantic import ValidationError

from robotd.config import Settings, as_plain
from robotd.config_change import merge_controller_change
from robotd.core import tick_io as core
from robotd.core.params import ControllerParams
from robotd.events import EventLimiter
from robotd.inbox import Inbox, Source, Verdict
from robotd.messages import CmdVel, Goal, PayloadError, describe, tune_command_from_payload


class Announce(Protocol):
    def __call__(self, kind: str, text: str, *, key: str | None = None,
                 data: dict[str, Any] | None = None) -> None: ...


Answer = Callable[[dict[str, Any] | None, str | None], None]
"""Called once with (reply, None) when a config change was applied, or (None, why)."""


class CommandPort:
    """Validated, source-tagged commands into the inbox; config changes; rejections."""

    def __init__(
        self,
        inbox: Inbox,
        settings: Settings,
        params: Callable[[], ControllerParams],
        announce: Announce,
        record: Callable[[str, Mapping[str, Any]], None],
        clock: Callable[[], float] = time.monotonic,
        on_estop: Callable[[], None] | None = None,
        limiter: EventLimiter | None = None,
    ) -> None:
        self.inbox = inbox
        self._on_estop = on_estop  # after every e-stop: the daemon keeps the latch on disk
        self.settings = settings
        self._params = params
        self._announce = announce
        self._record = record
        self._clock = clock
        self.limiter = limiter or EventLimiter()  # the daemon's, shared with its announcer
        self.rejected: dict[str, int] = {}
        self.rejected_by_source: dict[str, int] = {}
        self.revision = 0
        self._pending_params: ControllerParams | None = None
        self._waiting: list[Answer] = []
        self._config_times: deque[float] = deque()  # the accepted changes of the last second
        self.motion_count = 0
        """Motion commands (cmd_vel, goal, tune) accepted so far, from every source and client:
        a front-end keeps the count after its client's last one, and a client that went away
        owes a stop only if nobody has commanded since (:func:`owes_stop`)."""
        self.motion_lock: str | None = None
        """Why motion is refused until a wiring check passed (None: not locked); only the
        check's own ``spin`` passes."""

    # ------------------------------------------------------------------ commands

    def cmd_vel(self, source: Source, linear: float, angular: float,
                at: float | None = None) -> Verdict:
        """``at``: when it arrived, on the port's clock (default now): a front-end that holds
        its inputs until the tick passes it, so the deadman counts from the arrival."""
        try:
            msg = CmdVel.model_validate({"linear": linear, "angular": angular})
        except ValidationError as exc:
            return self._refuse(source, "cmd_vel", describe(exc))
        verdict = self._submit(source, "cmd_vel",
                               core.CmdVel(msg.linear, msg.angular, self._arrival(at)))
        if verdict.accepted:  # logged in the tick's /control/input.commands, exactly
            self._note_limited(source, msg)
        return verdict

    def goal(self, source: Source, x: float, y: float, theta: float | None,
             at: float | None = None) -> Verdict:
        try:
            msg = Goal.model_validate({"x": x, "y": y, "theta": theta})
        except ValidationError as exc:
            return self._refuse(source, "goal", describe(exc))
        verdict = self._submit(source, "goal",
                               core.Goal(msg.x, msg.y, msg.theta, self._arrival(at)))
        if verdict.accepted:
            self._record("/goal", msg.model_dump())
        return verdict

    def stop(self, source: Source, size: int = 0) -> None:
        """A soft stop: never refused; cleared by the next motion command. Logged once per
        tick: the stops after the first are merged into it (see ``Inbox.submit``)."""
        merged = self.inbox.stop_queued
        self.inbox.submit(source, core.Stop(t=self._clock()))
        if not merged:
            self._record("/stop", {"size": size})

    def estop(self, source: Source, reason: str | None = None, at: float | None = None) -> None:
        """``at``: when it arrived (default now): a release that arrived after it but is
        handled first in the same drain, or before it, is told apart by it."""
        self.inbox.estop(source, None if reason is None else _text(reason), self._arrival(at),
                         time.time())
        if self._on_estop is not None:
            self._on_estop()

    def release(self, source: Source, reason: str | None = None,
                at: float | None = None, presses: int | None = None) -> None:
        """``at``: when it arrived (default now), as for ``cmd_vel``: a command sent after
        the release but handled in the same drain is not taken for one sent while latched.
        ``presses``: the e-stop presses its sender saw, if it says."""
        self.inbox.release(source, None if reason is None else _text(reason),
                           self._arrival(at), presses)

    def tune(self, source: Source, payload: bytes, at: float | None = None) -> Verdict:
        try:
            command = tune_command_from_payload(payload, self._arrival(at))
        except PayloadError as exc:
            return self._refuse(source, "tune", str(exc))
        verdict = self._submit(source, "tune", command)
        if verdict.accepted:
            self._record("/tune", json.loads(payload))
        return verdict

    def tune_alive(self, source: Source, at: float | None = None) -> None:
        """The running experiment's client is still there (any payload): never refused; an
        experiment with none for ``controller.tune_deadman`` is aborted. Not logged apart:
        the tick's /control/input.commands holds the one it took."""
        self.inbox.submit(source, core.TuneAlive(self._arrival(at)))

    def _arrival(self, at: float | None) -> float:
        # Never later than now: a stamp from the future would outlive the deadman.
        now = self._clock()
        return now if at is None else min(at, now)

    def reject(self, source: Source, key: str, reason: str) -> None:
        """A front-end's own refusal (wire format, size, schema): counted and announced."""
        self._refuse(source, key, reason)

    # ------------------------------------------------------------------ config

    def reject_config(self, source: Source, reason: str) -> None:
        """A refused config change, by the port or by a front-end's parser: counted and
        announced the same way (``config_rejected``)."""
        reason = _text(reason, REFUSAL_MAX_CHARS)
        self.rejected["config"] = self.rejected.get("config", 0) + 1
        self.rejected_by_source[source] = self.rejected_by_source.get(source, 0) + 1
        if self.limiter.allow(f"{source}/config", self._clock()):
            self._announce("config_rejected", f"config change rejected: {reason}",
                           key="config", data={"source": source})

    def live_params(self) -> ControllerParams:
        return self._pending_params or self._params()

    def live_config(self) -> dict[str, Any]:
        live = self.settings.model_copy(update={"controller": self.live_params()})
        return {"revision": self.revision, "config": as_plain(live)}

    def propose_config(self, source: Source, change: Mapping[str, Any],
                       answer: Answer) -> None:
        """Validate ``{"controller": {...}}`` now and apply it at the next tick; ``answer``
        gets the reply (``{"revision", "config"}``) once the tick applied it, or an error text
        if the daemon stops first. Raises :class:`PayloadError` (counted and announced) when
        the change is refused."""
        try:
            if set(change) != {"controller"} or not isinstance(change["controller"], Mapping):
                raise PayloadError('expected {"controller": {...}}')
            now = self._clock()
            while self._config_times and now - self._config_times[0] >= 1.0:
                self._config_times.popleft()
            if len(self._config_times) >= CONFIG_CHANGES_PER_SECOND:
                raise PayloadError(f"too many config changes: at most "
                                   f"{CONFIG_CHANGES_PER_SECOND} a second; try again")
            params = merge_controller_change(self.live_params(), change["controller"])
        except PayloadError as exc:
            self.reject_config(source, str(exc))
            raise
        self._config_times.append(now)
        self._pending_params = params
        self.revision += 1
        self._announce("config_changed", f"config revision {self.revision} accepted",
                       key="config", data={"change": change["controller"], "source": source})
        self._record("/config", {"revision": self.revision, "change": change["controller"],
                                 "config": self.live_config()["config"]})
        self._waiting.append(answer)

    async def change_config(self, source: Source, change: Mapping[str, Any]) -> dict[str, Any]:
        """:meth:`propose_config` for asyncio front-ends: the reply, or PayloadError."""
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()

        def answer(reply: dict[str, Any] | None, error: str | None) -> None:
            if future.done():
                return
            if reply is not None:
                future.set_result(reply)
            else:
                future.set_exception(PayloadError(error or "not applied"))

        self.propose_config(source, change, answer)
        return await future

    def take_params(self) -> ControllerParams | None:
        """For the control loop: parameters to apply at this tick, if any."""
        params, self._pending_params = self._pending_params, None
        return params

    def params_applied(self) -> None:
        """For the control loop: the tick applied them; answer everyone who waited."""
        reply = self.live_config()
        waiting, self._waiting = self._waiting, []
        for answer in waiting:
            answer(reply, None)

    def cancel_waiting(self, why: str) -> None:
        waiting, self._waiting = self._waiting, []
        for answer in waiting:
            answer(None, why)

    # ------------------------------------------------------------------ internals

    def _submit(self, source: Source, key: str, command: core.Command) -> Verdict:
        if self.motion_lock is not None and not (
                isinstance(command, core.Tune) and command.experiment == "spin"):
            return self._refuse(source, key, self.motion_lock)
        verdict = self.inbox.submit(source, command)
        if not verdict.accepted:
            assert verdict.reason is not None
            self._refuse(source, key, verdict.reason)
        elif isinstance(command, core.CmdVel | core.Goal | core.Tune):
            self.motion_count += 1
        return verdict

    def _refuse(self, source: Source, key: str, reason: str) -> Verdict:
        reason = _text(reason, REFUSAL_MAX_CHARS)
        self.rejected[key] = self.rejected.get(key, 0) + 1
        self.rejected_by_source[source] = self.rejected_by_source.get(source, 0) + 1
        if self.limiter.allow(f"{source}/{key}", self._clock()):
            self._announce("rejected", f"{key} rejected: {reason}", key=key,
                           data={"source": source})
        return Verdict(False, reason)

    def _note_limited(self, source: Source, msg: CmdVel) -> None:
        limits = self.live_params().limits
        over = []
        for name, value, lim in (("linear", msg.linear, limits.linear),
                                 ("angular", msg.angular, limits.angular)):
            hi, lo = lim.max_velocity, lim.resolved.min_velocity
            if (hi is not None and value > hi) or (lo is not None and value < lo):
                over.append(f"{name} {value} outside [{lo}, {hi}]")
        if over and self.limiter.allow(f"{source}/cmd_vel/limited", self._clock()):
            self._announce("limited", "cmd_vel limited: " + "; ".join(over), key="cmd_vel",
                           data={"source": source})


def owes_stop(last_cmd_vel: float | None, now: float, cmd_timeout: float, *, own: int,
              latest: int) -> bool:
    """Whether a front-end's client that went away (a page, a Foxglove client) owes the robot
    a stop for what it set going: for its goal (`last_cmd_vel` None: a goal has no deadman),
    or for its cmd_vel stream while the deadman still holds it (`cmd_timeout` after its last
    accepted cmd_vel); past that, a stop would end what another source is doing then. And
    only while its motion is the robot's: `own` is :attr:`CommandPort.motion_count` after its
    last accepted command, `latest` the count now; a command from anyone since (another page,
    robotctl) took the robot over, and the stop would end that one's goal."""
    if own != latest:
        return False
    return last_cmd_vel is None or now - last_cmd_vel <= cmd_timeout


CONFIG_CHANGES_PER_SECOND = 10
"""Accepted config changes a second, from all sources together: each costs the loop 0.7-2.5
ms (the merge, a revision, its event and log record, Foxglove's parameters re-sent), and a
flood of valid ones (5000 Foxglove parameter sets, 3000 config queries) had held it seconds
without a tick, the e-stop with it."""

REASON_MAX_CHARS = 200
"""A latch's or a release's reason at most: it goes into every status and event."""
REFUSAL_MAX_CHARS = 1000
"""A refusal's text at most (an event, a log line, a verdict): a front-end's own message
quoting what it refused may be long."""


def _text(reason: str, limit: int = REASON_MAX_CHARS) -> str:
    """Text from outside as every output can carry it: UTF-8 (JSON parsers let a lone
    surrogate such as "\\ud800" through, and the ROS 2 bridge's encoding of the status
    then raised, ending the daemon), bounded."""
    text = reason.encode("utf-8", "replace").decode("utf-8")
    return text if len(text) <= limit else text[:limit - 3] + "..."
