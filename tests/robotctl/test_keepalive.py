"""robotctl's keep-alives for an experiment (the daemon's deadman: tune/alive)."""

from __future__ import annotations

from typing import Any

from robotctl.session import TUNE_ALIVE_S, TuneKeepAlive


class _Session:
    def __init__(self) -> None:
        self.puts: list[tuple[str, Any]] = []

    def put(self, key: str, payload: Any) -> None:
        self.puts.append((key, payload))


def test_beats_at_most_every_interval_and_names_the_acl_when_the_daemon_missed_them(
        monkeypatch: Any) -> None:
    clock = [100.0]
    monkeypatch.setattr("robotctl.session.time.monotonic", lambda: clock[0])
    session = _Session()
    alive = TuneKeepAlive(session, "robot/bot/tune/alive")  # type: ignore[arg-type]
    for step in (0.05, 0.1, 0.05, 0.05, 0.3):  # the wait loop's pace varies
        clock[0] += step
        alive.beat()
    # at 100.2 (due at +0.2) and at 100.55 (due at 100.4): never more often than the interval
    assert [k for k, _ in session.puts] == ["robot/bot/tune/alive"] * 2
    assert TUNE_ALIVE_S == 0.2
    stopped = "step left: stopped"
    assert alive.explain(stopped) == stopped
    deadman = "step left: no keep-alive from its client for 1.0 s"
    hint = alive.explain(deadman)
    assert hint.startswith(deadman) and "does the ACL allow robot/bot/tune/alive?" in hint
