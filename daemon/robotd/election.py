"""One master per robot name: the rule of the start-up election (pure).

Every daemon declares a per-instance liveliness token ``robot/<name>/instance/<zid>`` first and
watches ``robot/<name>/instance/*`` with history. A shared token cannot do this: two holders of
``robot/<name>/alive`` give one reply, and two daemons started together both pass a
get-then-declare check. So, after a settle window long enough for tokens to propagate:

- a daemon already holding ``alive`` wins: the newcomer refuses to start;
- among newcomers that see each other, the smallest zid wins;
- only the winner declares ``alive``.
"""

from __future__ import annotations

from collections.abc import Iterable


def rival(self_zid: str, instances: Iterable[str], alive_present: bool) -> str | None:
    """The instance this daemon must yield to, or None when it is the master.

    ``instances``: zids of every instance token seen (this one's included or not);
    ``alive_present``: some daemon already holds ``robot/<name>/alive``."""
    others = sorted(z for z in set(instances) if z != self_zid)
    if alive_present:
        return others[0] if others else "a running daemon"
    smaller = [z for z in others if z < self_zid]
    return smaller[0] if smaller else None
