"""robotctl's dispatch: what a command that does not catch an interruption leaves the user."""

from __future__ import annotations

import pytest

from robotctl import cli, cmd_live


@pytest.mark.parametrize(("raised", "said"), [
    (KeyboardInterrupt(), "robotctl: interrupted\n"),  # Ctrl-C
    (KeyboardInterrupt("SIGTERM"), "robotctl: interrupted (SIGTERM)\n"),  # taken as Ctrl-C
])
def test_an_interruption_no_command_caught_is_said(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        raised: KeyboardInterrupt, said: str) -> None:
    def interrupted(_args: object) -> int:
        raise raised

    monkeypatch.setattr(cmd_live, "cmd_status", interrupted)
    assert cli.main(["status"]) == cli.EXIT_FAILED
    assert capsys.readouterr().err == said
