"""The daemon's live config, read from its ``config`` query's reply in one place.

The reply (``{"revision", "config"}``) comes from outside robotctl: another version of robotd,
or any queryable on the key, may give another shape. Each reader here takes what it needs
and treats anything else as missing, so the commands say what was missing instead of
failing on a type they did not expect.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from robotctl.cli import CommandFailed
from robotctl.session import key

CONFIG_QUERY_TIMEOUT_S = 1.0


def controller_table(reply: Any) -> dict[str, Any] | None:
    """``config.controller`` of a config reply: a table, or None where there is none."""
    config = reply.get("config") if isinstance(reply, dict) else None
    controller = config.get("controller") if isinstance(config, dict) else None
    return controller if isinstance(controller, dict) else None


def controller_section(reply: Any, name: str) -> dict[str, Any] | None:
    """``config.controller.<name>`` of a config reply: a table, or None where there is none."""
    controller = controller_table(reply)
    section = controller.get(name) if controller is not None else None
    return section if isinstance(section, dict) else None


def positive_number(table: Any, name: str) -> float | None:
    """``table[name]`` if ``table`` is a table and that a finite number above 0 (not a bool),
    else None."""
    value = table.get(name) if isinstance(table, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    value = float(value)
    return value if math.isfinite(value) and value > 0 else None


def query_config(session: Any, args: argparse.Namespace) -> Any:
    """The daemon's config reply; its absence or refusal ends the command."""
    from robotctl.cmd_live import _query_json

    try:
        return _query_json(session, key(args, "config"), timeout=CONFIG_QUERY_TIMEOUT_S)
    except ValueError as exc:  # a refusal, no answer, not JSON; Unreachable ends it as it is
        raise CommandFailed(f"robotd did not give its config: {exc}") from None


def live_geometry(session: Any, args: argparse.Namespace, numbers: tuple[str, ...],
                  flags: tuple[str, ...] = ()) -> dict[str, Any]:
    """These keys of the live ``controller.geometry`` (see :func:`geometry_values`)."""
    return geometry_values(query_config(session, args), numbers, flags)


def geometry_values(reply: Any, numbers: tuple[str, ...],
                    flags: tuple[str, ...] = ()) -> dict[str, Any]:
    """These keys of a config reply's ``controller.geometry``: each of ``numbers`` a positive
    number, each of ``flags`` a bool (False where absent, the daemon's default), or the
    command ends naming the one that is not."""
    geometry = controller_section(reply, "geometry")
    if geometry is None:
        raise CommandFailed(f"robotd's config has no controller.geometry: {reply!r:.200}")
    found: dict[str, Any] = {}
    for name in numbers:
        value = positive_number(geometry, name)
        if value is None:
            raise CommandFailed(f"robotd's controller.geometry.{name} is no positive number: "
                                f"{geometry.get(name)!r:.80}")
        found[name] = value
    for name in flags:
        flag = geometry.get(name, False)
        if not isinstance(flag, bool):
            raise CommandFailed(f"robotd's controller.geometry.{name} is no true or false: "
                                f"{flag!r:.80}")
        found[name] = flag
    return found
