"""A config query nobody answers in time is "no answer", not a refusal.

`_query_json` had turned Zenoh's own "Timeout" reply into the ValueError of a daemon's refusal,
and `gains set` said "gain change refused: Timeout" of a change a slow daemon may still apply.
The fake daemon's config queryable keeps each query without answering (Zenoh then replies
"Timeout" itself; a queryable that drops the query unanswered, or none at all, gives no reply).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from tests.robotctl.test_odd_replies import FakeRobot


class SlowRobot(FakeRobot):
    """:class:`FakeRobot` whose config queryable never answers (``answer`` "never"), answers
    with its own error "Timeout" ("timeout-error"), or as FakeRobot does ("as-told")."""

    def __init__(self, name: str) -> None:
        self.answer = "never"
        self.held: list[zenoh.Query] = []  # kept: a dropped query is finalized, not timed out
        super().__init__(name)

    def _config(self, query: zenoh.Query) -> None:
        if self.answer == "never":
            self.held.append(query)
        elif self.answer == "timeout-error":
            query.reply_err("Timeout")
        else:
            super()._config(query)

    def close(self) -> None:
        self.held.clear()
        super().close()


@pytest.fixture(scope="module")
def slow() -> Iterator[SlowRobot]:
    robot = SlowRobot("slow")
    try:
        yield robot
    finally:
        robot.close()


def test_gains_set_without_an_answer_says_it_may_be_applied(slow: SlowRobot) -> None:
    slow.answer = "never"
    proc = slow.ctl("gains", "set", "both", "kp=1")
    assert proc.returncode == 1, proc.stderr
    assert "refused" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert "no answer from robotd 'slow' within 1 s" in proc.stderr
    assert "may or may not" in proc.stderr and "robotctl gains get" in proc.stderr


def test_a_daemon_error_reading_timeout_is_still_a_refusal(slow: SlowRobot) -> None:
    """Told apart by who replied, not by the text: the daemon's own error says "Timeout" here."""
    slow.answer = "timeout-error"
    proc = slow.ctl("gains", "set", "both", "kp=1")
    assert proc.returncode == 1 and "gain change refused: Timeout" in proc.stderr, proc.stderr


def test_query_json_raises_no_answer_only_for_no_answer(slow: SlowRobot) -> None:
    from robotctl.cmd_live import NoAnswer, _query_json
    from robotctl.session import Unreachable, make_config

    args = argparse.Namespace(zenoh_config=None, connect=[slow.endpoint])
    session = zenoh.open(make_config(args))
    try:
        slow.answer = "never"
        with pytest.raises(NoAnswer, match=r"no answer from robot/slow/config within 0\.5 s"):
            _query_json(session, "robot/slow/config", timeout=0.5)
        slow.answer, slow.config = "as-told", None  # the daemon's error reply
        with pytest.raises(ValueError, match="nope") as refused:
            _query_json(session, "robot/slow/config", timeout=0.5)
        assert not isinstance(refused.value, NoAnswer)
        slow.answer = "timeout-error"  # its text is Zenoh's, but the daemon sent it
        with pytest.raises(ValueError, match="Timeout") as refused:
            _query_json(session, "robot/slow/config", timeout=0.5)
        assert not isinstance(refused.value, NoAnswer)
        slow.answer = "as-told"
        slow.config = {"config": {}}
        reply: Any = _query_json(session, "robot/slow/config", timeout=0.5)
        assert reply == {"config": {}}
        with pytest.raises(Unreachable):  # no queryable at all: no reply, as before
            _query_json(session, "robot/slow/nothing", timeout=0.5)
    finally:
        session.close()
