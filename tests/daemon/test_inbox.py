"""The command inbox, without I/O: caps, ordering, the e-stop latch, source priorities."""

from __future__ import annotations

import pytest

from robotd.core.tick_io import CmdVel, Goal, Stop, TuneAlive
from robotd.inbox import EstopState, Inbox, InboxParams


def test_stops_come_last_whatever_the_arrival_order() -> None:
    inbox = Inbox()
    inbox.submit("zenoh", Stop(t=0.0))
    inbox.submit("web", CmdVel(0.2, 0.0, t=0.01))
    inbox.submit("ros2", Goal(1.0, 0.0, None, t=0.02))
    batch = inbox.take(0.1)
    assert [type(c).__name__ for c in batch.commands] == ["CmdVel", "Goal", "Stop"]
    assert inbox.take(0.2).commands == ()


def test_the_stops_of_a_tick_are_one_stop_however_many_come() -> None:
    inbox = Inbox()
    inbox.submit("web", CmdVel(0.2, 0.0, t=0.0))
    for k in range(60_000):  # a client calling its stop service in a loop
        assert inbox.submit("foxglove", Stop(t=0.001 + k * 1e-7)).accepted
        assert inbox.stop_queued
    inbox.submit("web", CmdVel(0.3, 0.0, t=0.02))
    batch = inbox.take(0.1)
    # the first stop, after every motion command of the tick, as before: the same effect
    assert batch.commands == (CmdVel(0.2, 0.0, t=0.0), CmdVel(0.3, 0.0, t=0.02), Stop(t=0.001))
    assert not inbox.stop_queued
    inbox.submit("zenoh", Stop(t=0.15))  # the next tick has its own
    assert inbox.take(0.2).commands == (Stop(t=0.15),)


def test_the_flood_cap_counts_and_never_drops_a_stop() -> None:
    inbox = Inbox(InboxParams(max_commands_per_tick=3))
    verdicts = [inbox.submit("zenoh", CmdVel(0.1, 0.0, t=0.0)) for _ in range(5)]
    inbox.submit("zenoh", Stop(t=0.0))
    assert [v.accepted for v in verdicts] == [True, True, True, False, False]
    assert "more than 3 commands" in (verdicts[-1].reason or "")
    assert inbox.counters.dropped_flood == 2
    assert isinstance(inbox.take(0.1).commands[-1], Stop)


def test_latch_discards_pending_and_new_motion_and_holds_a_stop_every_tick() -> None:
    inbox = Inbox()
    inbox.submit("zenoh", CmdVel(0.2, 0.0, t=0.0))
    inbox.estop("web", "bumped", now=0.05, stamp=1000.0)
    refused = inbox.submit("zenoh", Goal(1.0, 1.0, None, t=0.06))
    assert not refused.accepted and "e-stop latched by web (bumped)" in (refused.reason or "")
    batch = inbox.take(0.1)
    assert len(batch.commands) == 1 and isinstance(batch.commands[0], Stop)
    assert [n.kind for n in batch.notices] == ["estop"]
    assert "1 pending commands discarded" in batch.notices[0].text
    assert inbox.counters.discarded_latched == 2
    for k in range(5):  # every tick while latched
        assert isinstance(inbox.take(0.2 + k / 10).commands[-1], Stop)
    assert inbox.estop_state == EstopState(True, 1000.0, "web", "bumped", presses=1)


def test_a_second_estop_keeps_the_first_one() -> None:
    inbox = Inbox()
    inbox.estop("web", "first", now=0.0, stamp=1.0)
    inbox.estop("zenoh", "second", now=1.0, stamp=2.0)
    assert inbox.estop_state.source == "web" and inbox.estop_state.since == 1.0


def test_release_then_only_new_commands_move() -> None:
    inbox = Inbox()
    inbox.estop("zenoh", None, now=0.0, stamp=1.0)
    inbox.take(0.1)
    inbox.release("web", "clear", now=0.15)
    batch = inbox.take(0.2)
    assert batch.commands == ()  # nothing resumes by itself
    assert [n.kind for n in batch.notices] == ["release"]
    assert inbox.submit("zenoh", CmdVel(0.1, 0.0, t=0.3)).accepted


def test_a_command_sent_while_latched_and_handed_over_after_the_release_is_refused() -> None:
    # The Zenoh bus hands its cmd_vel over at the tick: one that arrived before a release
    # (another front-end's) is from before it, and must not resume.
    inbox = Inbox()
    inbox.estop("zenoh", None, now=0.0, stamp=1.0)
    inbox.take(0.05)
    inbox.release("web", "clear", now=0.15)
    late = inbox.submit("zenoh", CmdVel(0.3, 0.0, t=0.1))
    assert not late.accepted and "sent while the e-stop was latched" in (late.reason or "")
    assert inbox.counters.discarded_latched == 1
    assert inbox.take(0.2).commands == ()
    assert inbox.submit("zenoh", CmdVel(0.3, 0.0, t=0.16)).accepted


def test_a_batch_is_in_arrival_order_whoever_handed_it_over_first() -> None:
    inbox = Inbox()
    assert inbox.submit("web", CmdVel(0.2, 0.0, t=0.05)).accepted  # handed over on arrival
    assert inbox.submit("zenoh", CmdVel(0.1, 0.0, t=0.01)).accepted  # at the tick
    assert inbox.submit("zenoh", Stop(t=0.02)).accepted
    assert [c.t for c in inbox.take(0.1).commands] == [0.01, 0.05, 0.02]  # stops last


def test_release_when_not_latched_is_announced_and_harmless() -> None:
    inbox = Inbox()
    inbox.release("web", None, now=0.0)
    assert "not latched" in inbox.take(0.0).notices[0].text


def test_a_flood_of_no_op_releases_is_one_notice_a_tick_per_source() -> None:
    """3000 releases while not latched were 3000 events inside one tick, before its motor
    command: the loop went 0.8 s without a tick."""
    inbox = Inbox()
    for i in range(3000):
        inbox.release("zenoh", None, now=i * 1e-5)
    inbox.release("web", None, now=0.05)
    assert [n.text for n in inbox.take(0.1).notices] == [
        "release from zenoh: not latched (3000 times)", "release from web: not latched"]
    inbox.estop("web", None, now=1.0, stamp=0.0)
    inbox.take(1.0)
    for _ in range(5):  # sent before the latch, handled after it
        inbox.release("zenoh", None, now=0.5)
    notices = inbox.take(1.1).notices
    assert len(notices) == 1 and notices[0].text.endswith("which holds (5 times)")
    assert inbox.estop_state.latched
    assert inbox.take(1.2).notices == ()  # counted afresh each tick


def test_a_higher_priority_stream_holds_control_until_its_deadman_expires() -> None:
    inbox = Inbox(InboxParams(priorities={"web": 20, "zenoh": 10}, default_timeout=0.5))
    assert inbox.submit("web", CmdVel(0.1, 0.0, t=1.0)).accepted
    lower = inbox.submit("zenoh", CmdVel(0.3, 0.0, t=1.2))
    assert not lower.accepted and "web has control (priority 20 > 10)" in (lower.reason or "")
    assert not inbox.submit("zenoh", Goal(1.0, 0.0, None, t=1.3)).accepted
    assert inbox.submit("zenoh", Stop(t=1.3)).accepted  # a stop is never refused
    assert inbox.submit("zenoh", CmdVel(0.3, 0.0, t=1.6)).accepted  # web's deadman expired
    assert inbox.counters.refused_priority == 2


def test_equal_priorities_let_the_newest_command_win() -> None:
    inbox = Inbox()
    assert inbox.submit("web", CmdVel(0.1, 0.0, t=0.0)).accepted
    assert inbox.submit("ros2", CmdVel(0.2, 0.0, t=0.01)).accepted


def test_a_flood_of_stops_is_one_stop_record_a_tick() -> None:
    from robotd.commands import CommandPort
    from robotd.config import Settings

    settings = Settings()
    records: list[tuple[str, object]] = []
    inbox = Inbox()
    port = CommandPort(inbox, settings, lambda: settings.controller,
                       lambda kind, text, **_kw: None,
                       lambda topic, payload: records.append((topic, payload)))
    for _ in range(1000):
        port.stop("foxglove", 2)
    assert records == [("/stop", {"size": 2})]  # not 1000 records pushing ticks out of the log
    assert [type(c).__name__ for c in inbox.take(0.1).commands] == ["Stop"]
    port.stop("zenoh")
    assert records[-1] == ("/stop", {"size": 0}) and len(records) == 2  # the next tick's own


def test_one_sources_flood_leaves_another_sources_share() -> None:
    """The cap is per source: a script's flood had used up the tick, and the web joystick of
    higher priority was refused as a flood while the flooder drove."""
    inbox = Inbox(InboxParams(priorities={"web": 30, "zenoh": 20}))
    cap = inbox.params.max_commands_per_tick
    for k in range(cap + 44):
        inbox.submit("zenoh", CmdVel(0.8, 0.0, t=1.0 + k * 1e-5))
    assert inbox.counters.dropped_flood == 44
    assert inbox.submit("web", CmdVel(0.1, 0.0, t=1.01)).accepted
    batch = inbox.take(1.05)
    assert batch.commands[-1] == CmdVel(0.1, 0.0, t=1.01)  # web's, last by arrival


def test_a_lower_source_sent_after_a_higher_streams_first_cmd_vel_loses_the_tick() -> None:
    """The bus hands its cmd_vel over at the tick, the others at once: a lower-priority command
    sent 10 ms after the higher stream began had been accepted, came last and drove on."""
    inbox = Inbox(InboxParams(priorities={"zenoh": 20, "ros2": 10}))
    assert inbox.submit("ros2", CmdVel(0.5, 0.0, t=1.01)).accepted  # handed over at once
    assert inbox.submit("ros2", Goal(3.0, 0.0, None, t=1.02)).accepted
    assert inbox.submit("zenoh", CmdVel(0.0, 0.0, t=1.00)).accepted  # at the tick
    batch = inbox.take(1.05)
    assert batch.commands == (CmdVel(0.0, 0.0, t=1.00),)
    why = "dropped at the tick: zenoh has control (priority 20 > 10)"
    assert [(n.kind, n.source, n.key, n.text) for n in batch.notices] == [
        ("rejected", "ros2", "cmd_vel", why), ("rejected", "ros2", "goal", why)]
    assert inbox.counters.refused_priority == 2
    assert not inbox.submit("ros2", CmdVel(0.5, 0.0, t=1.1)).accepted  # zenoh holds it


def test_a_lower_source_sent_before_the_higher_stream_began_keeps_its_place() -> None:
    inbox = Inbox(InboxParams(priorities={"zenoh": 20, "ros2": 10}))
    assert inbox.submit("ros2", CmdVel(0.5, 0.0, t=0.99)).accepted
    assert inbox.submit("zenoh", CmdVel(0.1, 0.0, t=1.00)).accepted
    assert inbox.take(1.05).commands == (CmdVel(0.5, 0.0, t=0.99), CmdVel(0.1, 0.0, t=1.00))


def test_a_command_sent_before_a_stop_cannot_outlive_it() -> None:
    inbox = Inbox()
    inbox.submit("web", Stop(t=1.000))
    assert inbox.take(1.010).commands == (Stop(t=1.000),)
    late = inbox.submit("ros2", CmdVel(0.5, 0.0, t=0.995))  # sent before, handed over after
    assert not late.accepted and late.reason == "sent before a stop: send it again"
    assert inbox.counters.discarded_stopped == 1
    assert inbox.submit("ros2", CmdVel(0.5, 0.0, t=1.02)).accepted  # sent after: drives


def test_a_keep_alive_is_never_refused_never_motion_and_one_a_tick() -> None:
    """It starts nothing: the latch, the priorities and the flood cap are for what moves.
    Refused, an experiment's client would lose its experiment to another source's teleop."""
    inbox = Inbox(InboxParams(max_commands_per_tick=1, priorities={"web": 20, "zenoh": 10}))
    assert inbox.submit("web", CmdVel(0.1, 0.0, t=1.0)).accepted  # web holds control
    assert inbox.submit("zenoh", TuneAlive(1.1)).accepted
    assert inbox.submit("zenoh", TuneAlive(1.2)).accepted
    batch = inbox.take(1.3).commands
    assert [(type(c), c.t) for c in batch] == [(CmdVel, 1.0), (TuneAlive, 1.2)]
    inbox.estop("web", None, now=1.3, stamp=0.0)
    assert inbox.submit("zenoh", TuneAlive(1.4)).accepted
    batch = inbox.take(1.5).commands  # a keep-alive is no Stop (a tuple equals one)
    assert [(type(c), c.t) for c in batch] == [(TuneAlive, 1.4), (Stop, 1.5)]  # stops last
    assert inbox.counters.as_dict() == {"dropped_flood": 0, "discarded_latched": 0,
                                        "discarded_stopped": 0, "refused_priority": 0}


def test_config_changes_are_capped_a_second_across_sources() -> None:
    """Each costs the loop 0.7-2.5 ms: 5000 Foxglove parameter sets (or 3000 config queries)
    had held it seconds without a tick, and an e-stop behind them took 3.9 s."""
    from robotd.commands import CONFIG_CHANGES_PER_SECOND, CommandPort
    from robotd.config import Settings
    from robotd.messages import PayloadError

    settings = Settings()
    now = [100.0]
    announced: list[tuple[str, str]] = []
    port = CommandPort(Inbox(), settings, lambda: settings.controller,
                       lambda kind, text, **_kw: announced.append((kind, text)),
                       lambda topic, payload: None, clock=lambda: now[0])
    change = {"controller": {"cmd_timeout": 0.4}}
    for k in range(CONFIG_CHANGES_PER_SECOND):
        port.propose_config("foxglove" if k % 2 else "zenoh", change, lambda *_a: None)
    with pytest.raises(PayloadError, match="too many config changes: at most 10 a second"):
        port.propose_config("web", change, lambda *_a: None)
    assert port.revision == CONFIG_CHANGES_PER_SECOND
    now[0] += 1.0  # a second later: accepted again
    port.propose_config("zenoh", change, lambda *_a: None)
    assert port.revision == CONFIG_CHANGES_PER_SECOND + 1


def test_a_release_sent_before_the_latch_does_not_undo_it() -> None:
    """A bus release queued while a web page's E-STOP acted at once was handled after the
    latch and undid it: an e-stop pressed after the release was gone."""
    inbox = Inbox()
    inbox.estop("web", "bumped", now=2.0, stamp=1e9)
    inbox.release("zenoh", None, now=1.0)  # sent at 1.0, handled now
    assert inbox.estop_state.latched
    notices = [n.text for n in inbox.take(2.1).notices]
    assert any("refused: sent before the e-stop latched by web" in t for t in notices), notices
    inbox.release("zenoh", None, now=2.0)  # sent with the latch, or after it: it releases
    assert not inbox.estop_state.latched


def test_an_estop_pressed_again_while_latched_counts() -> None:
    """A web page's release, handled after a bus e-stop pressed 0.1 ms after it (the bus's
    wake-up ran first), found the robot latched and released it: the press while latched had
    counted for nothing (8 of 100 on a real daemon)."""
    inbox = Inbox()
    inbox.estop("web", "first", now=1.0, stamp=100.0)
    seen = inbox.estop_state.presses
    assert seen == 1
    inbox.estop("zenoh", "again", now=5.0, stamp=104.0)  # latched already: kept, and counted
    state = inbox.estop_state
    assert (state.source, state.since, state.presses) == ("web", 100.0, 2)
    inbox.release("web", "page", now=5.1, presses=seen)  # it saw one press
    assert inbox.estop_state.latched
    (notice,) = inbox.take(5.2).notices[-1:]
    assert "pressed again (by zenoh) since it saw 1 presses: release again" in notice.text
    inbox.release("zenoh", None, now=4.0)  # sent before the second press, handled after
    assert inbox.estop_state.latched
    inbox.release("web", "page", now=5.3, presses=2)  # seen both: it releases
    assert not inbox.estop_state.latched and inbox.estop_state.presses == 2
    inbox.estop("web", None, now=6.0, stamp=105.0)  # and the count goes on
    assert inbox.estop_state.presses == 3


def test_a_bus_estop_is_stamped_with_its_arrival() -> None:
    """A release that arrived after a bus e-stop, handled in the same drain, still releases."""
    from robotd.commands import CommandPort
    from robotd.config import Settings

    settings = Settings()
    now = [10.0]
    port = CommandPort(Inbox(), settings, lambda: settings.controller,
                       lambda kind, text, **_kw: None, lambda topic, payload: None,
                       clock=lambda: now[0])
    port.estop("zenoh", "bump", at=9.0)
    port.release("zenoh", None, at=9.5)
    assert not port.inbox.estop_state.latched
