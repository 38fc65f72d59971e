"""Requests sent to the fc that wait for its COMMAND_ACK (pure: the caller passes the
monotonic clock in seconds). Answers are matched per command, oldest first, as the fc
answers them in order."""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass

OnResult = Callable[[int | None], None]  # MAV_RESULT, or None: no answer before the deadline


@dataclass
class Pending:
    """A request sent to the fc whose COMMAND_ACK the bridge waits for."""

    command: int
    deadline_s: float
    on_result: OnResult


class PendingAcks:
    """The fc's outstanding commands, by MAV_CMD."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._waiting: dict[int, collections.deque[Pending]] = collections.defaultdict(
            collections.deque
        )

    def sent(self, command: int, now_s: float, on_result: OnResult) -> None:
        self._waiting[command].append(Pending(command, now_s + self.timeout_s, on_result))

    def acked(self, command: int, result: int) -> None:
        """The fc's COMMAND_ACK: the oldest request of ``command`` gets ``result`` (an
        unrequested ACK is ignored)."""
        waiting = self._waiting.get(command)
        if waiting:
            waiting.popleft().on_result(result)

    def expire(self, now_s: float) -> None:
        """Requests past their deadline get None."""
        for waiting in self._waiting.values():
            while waiting and waiting[0].deadline_s < now_s:
                waiting.popleft().on_result(None)
