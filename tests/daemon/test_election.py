"""The start-up election rule, without I/O."""

from __future__ import annotations

from robotd.election import rival


def test_alone_is_master() -> None:
    assert rival("bb", ["bb"], alive_present=False) is None
    assert rival("bb", [], alive_present=False) is None


def test_a_running_master_always_wins() -> None:
    assert rival("aa", ["aa", "ff"], alive_present=True) == "ff"
    assert rival("aa", ["aa"], alive_present=True) == "a running daemon"


def test_newcomers_that_see_each_other_pick_the_smallest_zid() -> None:
    assert rival("bb", ["bb", "aa", "cc"], alive_present=False) == "aa"
    assert rival("aa", ["bb", "aa", "cc"], alive_present=False) is None
