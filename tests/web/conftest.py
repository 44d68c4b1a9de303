# TEMPORARY until the shell lands on this branch: stand-ins of robotd.frontends / robotd.inbox.
import sys
import types
from dataclasses import dataclass
from typing import Any

if "robotd.frontends" not in sys.modules:
    try:
        import robotd.frontends  # noqa: F401
    except ModuleNotFoundError:
        fe = types.ModuleType("robotd.frontends")

        class FrontEndError(Exception):
            pass

        @dataclass
        class FrontEndContext:
            settings: Any
            commands: Any
            add_output: Any
            remove_output: Any
            status: Any
            loop: Any
            log: Any

        fe.FrontEndError = FrontEndError  # type: ignore[attr-defined]
        fe.FrontEndContext = FrontEndContext  # type: ignore[attr-defined]
        sys.modules["robotd.frontends"] = fe
        ib = types.ModuleType("robotd.inbox")

        @dataclass(frozen=True)
        class Verdict:
            accepted: bool
            reason: str | None = None

        @dataclass(frozen=True)
        class EstopState:
            latched: bool = False
            since: float | None = None
            source: str | None = None
            reason: str | None = None

        ib.Verdict = Verdict  # type: ignore[attr-defined]
        ib.EstopState = EstopState  # type: ignore[attr-defined]
        sys.modules["robotd.inbox"] = ib
