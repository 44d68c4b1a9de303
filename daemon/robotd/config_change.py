"""A run-time change of the controller's tunables, merged and validated (pure).

The ``config`` key (and every front-end that changes gains or limits) sends a partial object
``{"controller": {...}}``; it is merged into the live parameters and validated as a whole, so a
change is applied atomically or not at all.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from robotd.config import TUNABLE_SECTIONS, unknown_keys
from robotd.core.params import ControllerParams
from robotd.messages import PayloadError, describe, quote_key


def merge_controller_change(live: ControllerParams, change: Mapping[str, Any]) -> ControllerParams:
    """The live parameters with ``change`` applied, or :class:`PayloadError` naming the field."""
    if not change:
        raise PayloadError('nothing to change: give {"controller": {...}}')
    fixed = sorted(set(change) - TUNABLE_SECTIONS)
    if fixed:
        raise PayloadError(
            "; ".join(f"controller.{quote_key(k)}: cannot change at run time" for k in fixed)
            + f" (changeable: {', '.join(sorted(TUNABLE_SECTIONS))})"
        )
    merged = _deep_merge(live.model_dump(mode="json"), change)
    try:
        params = ControllerParams.model_validate_json(json.dumps(merged), strict=True)
    except ValidationError as exc:
        raise PayloadError(describe(exc, root="controller")) from None
    except ValueError as exc:  # NaN or infinity: json.dumps writes them, JSON refuses them
        raise PayloadError(f"controller: {exc}") from None
    unknown = unknown_keys(merged, params.model_dump(mode="json"))
    if unknown:
        raise PayloadError("; ".join(f"controller.{quote_key(u)}: unknown key" for u in unknown))
    return params


def _deep_merge(base: dict[str, Any], change: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in change.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out

