"""Requests to the device awaiting their Ack or Error, matched by sequence number and type."""

from __future__ import annotations

from typing import NamedTuple

from .messages import Configure, ConfigureBatch

Request = Configure | ConfigureBatch


class Pending(NamedTuple):
    request: int | None  # the caller's request number; None: the session's own (on connect)
    message: Request
    deadline: float


class PendingRequests:
    """What was asked and not yet answered, on one connection."""

    def __init__(self) -> None:
        self._by_seq: dict[int, Pending] = {}

    def add(self, seq: int, pending: Pending) -> None:
        self._by_seq[seq] = pending

    def deadlines(self) -> list[float]:
        return [p.deadline for p in self._by_seq.values()]

    def expired(self, now: float) -> list[Pending]:
        """Remove and return the requests whose answer is overdue."""
        late = [seq for seq, p in self._by_seq.items() if now >= p.deadline]
        return [self._by_seq.pop(seq) for seq in late]

    def answered(self, type_: int, seq: int) -> Pending | None:
        """The request an Ack/Error naming (type_, seq) answers, removed; None if none does."""
        p = self._by_seq.get(seq)
        if p is None or type_ != p.message.TYPE:
            return None
        return self._by_seq.pop(seq)

    def clear(self) -> list[Pending]:
        pending = list(self._by_seq.values())
        self._by_seq.clear()
        return pending
