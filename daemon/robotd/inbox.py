"""The command inbox: every front-end's commands, tagged with their source, in one place.

Pure (values in, values out; time is passed in). Every way in (the Zenoh bus, Foxglove, ROS 2,
the web console) turns what it receives into core commands and submits them here with its
:data:`Source`; the control loop takes one batch per tick. The inbox owns the rules that must
hold whatever the front-end:

- **flood caps**: at most ``max_commands_per_tick`` motion commands per tick and source; the
  rest are dropped and counted (a stop is never dropped; one source's flood does not use up
  another's share);
- **ordering**: stops are applied last within a tick, whatever order the front-ends delivered
  them in (different Zenoh keys are not ordered with respect to each other);
- **the e-stop latch**: :meth:`Inbox.estop` latches; while latched every motion command is
  discarded (not queued) and each batch holds a Stop; :meth:`Inbox.release` unlatches, and the
  robot stays still until a *new* command arrives (the controller holds a stop until then, and
  nothing older than the release is left to resume: a command that arrived before it, handed
  over later, is refused). Every e-stop counts, latched or not (``presses``): a release that
  names the presses it saw is refused if the e-stop was pressed again since, whichever
  front-end's hand-over came first;
- **arrival order**: a batch's motion commands are in the order they arrived (their ``t``),
  whichever front-end handed them over first (the Zenoh bus hands its cmd_vel over at the
  tick);
- **source priorities** (as ROS ``twist_mux``): a cmd_vel stream from a higher-priority source
  holds control until its own deadman expires; lower-priority cmd_vel and goals are refused
  meanwhile. Equal priorities: the newest command wins. Judged again over the tick's batch in
  arrival order: a lower-priority command handed over before a higher-priority stream's first
  cmd_vel (the bus hands its own over at the tick) but sent after it is dropped and announced;
- **stops**: a motion command sent before the last stop, handed over after that stop's tick,
  is refused (it would have outlived the stop);
- **keep-alives** (``TuneAlive``, an experiment's client still there): never refused, never
  counted as motion, one per tick (the newest); they start nothing, so no rule of motion
  applies to them, and without them the controller ends the experiment (its deadman).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, get_args

from robotd.core.tick_io import CmdVel, Command, Stop, TuneAlive, command_kind

Source = Literal["zenoh", "foxglove", "ros2", "web"]
SOURCES: tuple[Source, ...] = get_args(Source)

MAX_COMMANDS_PER_TICK = 256
"""A flood beyond this many motion commands within one tick is dropped (counted)."""


class Verdict(NamedTuple):
    """What became of one submitted command."""

    accepted: bool
    reason: str | None = None


ACCEPTED = Verdict(True)


class EstopState(NamedTuple):
    """The latch as status shows it: ``since`` is the Unix time (s) the latch was set;
    ``presses`` the e-stops received since the start, latched or not (a release may name the
    count it saw)."""

    latched: bool = False
    since: float | None = None
    source: str | None = None
    reason: str | None = None
    presses: int = 0

    def to_dict(self) -> dict[str, object]:
        return {"latched": self.latched, "since": self.since, "source": self.source,
                "reason": self.reason, "presses": self.presses}


class Notice(NamedTuple):
    """An event the shell publishes on the inbox's behalf (latch, release, refusals)."""

    kind: str
    text: str
    source: str | None = None
    key: str | None = None  # a refusal's command kind: counted and rate-limited as its key's


class Batch(NamedTuple):
    """One tick's commands (stops last), their sources (``sources[i]`` sent ``commands[i]``;
    ``estop`` for the latch's own stop) and what the shell should announce."""

    commands: tuple[Command, ...]
    notices: tuple[Notice, ...]
    sources: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class InboxParams:
    """Rules of the inbox. ``priorities``: higher wins; ``default_timeout``: how long a cmd_vel
    stream keeps control after its last command, s: the controller's deadman
    (``controller.cmd_timeout``), the same for every source, so that the inbox and the
    controller agree on who drives."""

    max_commands_per_tick: int = MAX_COMMANDS_PER_TICK
    priorities: Mapping[str, int] = field(default_factory=dict)
    default_timeout: float = 0.5

    def priority(self, source: str) -> int:
        return self.priorities.get(source, 0)


@dataclass(slots=True)
class InboxCounters:
    dropped_flood: int = 0
    discarded_latched: int = 0
    discarded_stopped: int = 0
    refused_priority: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"dropped_flood": self.dropped_flood, "discarded_latched": self.discarded_latched,
                "discarded_stopped": self.discarded_stopped,
                "refused_priority": self.refused_priority}


class Inbox:
    """Source-tagged commands in, one ordered batch per tick out."""

    def __init__(self, params: InboxParams | None = None, *, latched: EstopState | None = None):
        self.params = params or InboxParams()
        self._estop = latched or EstopState()
        self._pending: list[tuple[str, Command]] = []
        self._motion: dict[str, int] = {}  # motion commands pending, by source
        self._notices: list[Notice] = []
        self._repeats: dict[Notice, int] = {}  # no-op notices of this tick, by times sent
        self._stop_pending = False
        self._stop_queued = False
        self._last_cmd_vel: dict[str, float] = {}
        self._held: dict[str, float] = {}  # the streams as the last batch left them
        self._released_at = float("-inf")
        self._latched_at = float("-inf")  # the latest e-stop's
        self._pressed_by: str | None = None  # the latest e-stop's source
        self._stopped_at = float("-inf")
        self.counters = InboxCounters()

    @property
    def estop_state(self) -> EstopState:
        return self._estop

    @property
    def stop_queued(self) -> bool:
        """A Stop waits for the next tick (another one submitted now is merged into it)."""
        return self._stop_queued

    def submit(self, source: str, command: Command) -> Verdict:
        """Queue one command for the next tick, or say why not. ``command.t`` is its arrival
        time (host monotonic s), which the priorities compare against."""
        if isinstance(command, Stop):
            self._stop_pending = True
            # The tick's stops all act at its end (take): after the first, one more changes
            # nothing, and a client's flood of them must not grow the tick's batch.
            if not self.stop_queued:
                self._stop_queued = True
                self._pending.append((source, command))
            return ACCEPTED
        if isinstance(command, TuneAlive):
            # one is enough: the tick takes the newest (they arrive in order)
            self._pending = [e for e in self._pending if not isinstance(e[1], TuneAlive)]
            self._pending.append((source, command))
            return ACCEPTED
        if self._estop.latched:
            self.counters.discarded_latched += 1
            return Verdict(False, f"e-stop latched by {self._estop.source}"
                           + (f" ({self._estop.reason})" if self._estop.reason else "")
                           + ": release it first")
        if command.t < self._released_at:  # sent while latched, handed over since
            self.counters.discarded_latched += 1
            return Verdict(False, "sent while the e-stop was latched: send it again")
        if command.t < self._stopped_at:  # sent before a stop that has acted since
            self.counters.discarded_stopped += 1
            return Verdict(False, "sent before a stop: send it again")
        holder = self._holder(source, command.t, self._last_cmd_vel)
        if holder is not None:
            self.counters.refused_priority += 1
            return self._refusal(holder, source)
        count = self._motion.get(source, 0)
        if count >= self.params.max_commands_per_tick:
            self.counters.dropped_flood += 1
            return Verdict(False, f"more than {self.params.max_commands_per_tick} commands "
                           "in one tick")
        self._motion[source] = count + 1
        if isinstance(command, CmdVel):
            self._last_cmd_vel[source] = max(command.t, self._last_cmd_vel.get(source, command.t))
        self._pending.append((source, command))
        return ACCEPTED

    def estop(self, source: str, reason: str | None, now: float, stamp: float) -> None:
        """Latch at ``now`` (host monotonic s, when it was sent or arrived). Pressed again
        while latched, the latch keeps its source and time, but the press counts: a release
        sent before it, or naming fewer presses, is refused."""
        presses = self._estop.presses + 1
        self._pressed_by = source
        self._latched_at = max(self._latched_at, now)
        if self._estop.latched:
            self._estop = self._estop._replace(presses=presses)
            return
        self._estop = EstopState(True, stamp, source, reason, presses)
        dropped = self._drop_motion()
        self._stop_pending = True
        text = f"e-stop latched by {source}" + (f": {reason}" if reason else "")
        if dropped:
            text += f" ({dropped} pending commands discarded)"
        self._notices.append(Notice("estop", text, source))

    def _notice_once(self, notice: Notice) -> None:
        """A no-op's notice once a tick, with how many times it came: a flood of 3000 releases
        while not latched had been 3000 events inside one tick, before its motor command
        (0.8 s without a tick: the link went down)."""
        times = self._repeats.get(notice, 0)
        self._repeats[notice] = times + 1
        if not times:
            self._notices.append(notice)

    def release(self, source: str, reason: str | None, now: float,
                presses: int | None = None) -> None:
        """Unlatch at ``now`` (host monotonic s, the clock of the commands' ``t``). ``presses``:
        the count the releaser saw (``status.estop.presses``), if it says."""
        if not self._estop.latched:
            self._notice_once(Notice("release", f"release from {source}: not latched", source))
            return
        was = self._estop
        if now < self._latched_at:
            # Sent before the latch, handled after it (a bus release queued while a web page's
            # E-STOP acted at once): it had undone an e-stop pressed after it.
            self._notice_once(Notice(
                "release", f"release from {source} refused: sent before the e-stop latched by "
                f"{was.source}, which holds", source))
            return
        if presses is not None and presses < was.presses:
            # A web page's release handled after a bus e-stop pressed just after it (the bus's
            # wake-up ran first): the press had counted for nothing and the release undid it.
            self._notice_once(Notice(
                "release", f"release from {source} refused: the e-stop was pressed again "
                f"(by {self._pressed_by}) since it saw {presses} presses: release again",
                source))
            return
        self._estop = EstopState(presses=was.presses)
        # Nothing from before the release may resume: streams start over.
        self._last_cmd_vel.clear()
        self._held.clear()
        self._released_at = now
        text = (f"e-stop released by {source}" + (f": {reason}" if reason else "")
                + f" (latched by {was.source}); the robot waits for a new command")
        self._notices.append(Notice("release", text, source))

    def take(self, now: float) -> Batch:
        """This tick's commands in arrival order, stops last; while latched, always a Stop."""
        entries = sorted(self._pending, key=_arrival)  # stable: ties keep submission order
        kept = self._by_priority(entries)
        if self._estop.latched or self._stop_pending:
            motion = [e for e in kept if not isinstance(e[1], Stop)]
            stops = [e for e in kept if isinstance(e[1], Stop)] or [("estop", Stop(t=now))]
            kept = [*motion, *stops]
            self._stopped_at = max(self._stopped_at, *(c.t for _, c in stops))
        notices = tuple(n._replace(text=f"{n.text} ({times} times)")
                        if (times := self._repeats.get(n, 1)) > 1 else n for n in self._notices)
        batch = Batch(tuple(c for _, c in kept), notices, tuple(s for s, _ in kept))
        self._pending = []
        self._motion.clear()
        self._notices = []
        self._repeats.clear()
        self._stop_pending = False
        self._stop_queued = False
        self._forget_expired(now)
        self._held = dict(self._last_cmd_vel)
        return batch

    def restore_latch(self, state: EstopState) -> None:
        """Carry a latch across a restart of the inbox (same daemon, new parameters)."""
        self._estop = state

    # ------------------------------------------------------------------ internals

    def _holder(self, source: str, t: float, streams: Mapping[str, float]) -> str | None:
        """The higher-priority source whose cmd_vel stream (``streams``: its last cmd_vel's
        time) holds control at ``t``."""
        mine = self.params.priority(source)
        best: str | None = None
        for other, last in streams.items():
            if other == source or self.params.priority(other) <= mine:
                continue
            if t - last <= self.params.default_timeout and (
                best is None or self.params.priority(other) > self.params.priority(best)
            ):
                best = other
        return best

    def _refusal(self, holder: str, source: str) -> Verdict:
        return Verdict(False, f"{holder} has control (priority "
                       f"{self.params.priority(holder)} > {self.params.priority(source)})")

    def _by_priority(self, entries: list[tuple[str, Command]]) -> list[tuple[str, Command]]:
        """The batch's entries, each judged against the streams as they were when it was
        sent: a command submitted before the higher-priority cmd_vel that preceded it was."""
        streams = dict(self._held)
        kept: list[tuple[str, Command]] = []
        for source, command in entries:
            if not isinstance(command, Stop | TuneAlive):
                # only streams that had begun when it was sent
                began = {s: t for s, t in streams.items() if t <= command.t}
                holder = self._holder(source, command.t, began)
                if holder is not None:
                    self.counters.refused_priority += 1
                    self._notices.append(Notice(
                        "rejected", f"dropped at the tick: {self._refusal(holder, source).reason}",
                        source, command_kind(command)))
                    continue
                if isinstance(command, CmdVel):
                    streams[source] = command.t
            kept.append((source, command))
        self._last_cmd_vel = streams
        return kept

    def _forget_expired(self, now: float) -> None:
        for source, last in list(self._last_cmd_vel.items()):
            if now - last > self.params.default_timeout:
                del self._last_cmd_vel[source]

    def _drop_motion(self) -> int:
        kept = [e for e in self._pending if isinstance(e[1], Stop | TuneAlive)]
        dropped = len(self._pending) - len(kept)
        self._pending = kept
        self._motion.clear()
        self.counters.discarded_latched += dropped
        return dropped


def _arrival(entry: tuple[str, Command]) -> float:
    return entry[1].t
