"""When tandem-fc's periodic frames are due (monotonic wall s; pure, the shell passes the
clock): the HEARTBEAT (with FENCE_STATUS) at fc.toml's rate and at once when the mode or
arming changes (the lockstep simulator's pace follows it), the drop counters
(TANDEM_BUS_DROPS) every DROPS_PERIOD_S; a ground station's request sends both at once."""

from __future__ import annotations

from dataclasses import dataclass

from messages.drops import DROPS_PERIOD_S


@dataclass(frozen=True)
class Due:
    """What goes out now: the drop counters, the HEARTBEAT."""

    drops: bool
    heartbeat: bool


class Announcer:
    """The periodic frames' clock; ``heartbeat_period_s`` between two HEARTBEATs."""

    def __init__(self, heartbeat_period_s: float):
        self.heartbeat_period_s = heartbeat_period_s
        self.announced: tuple[int, bool] | None = None  # (mode, armed) of the last HEARTBEAT
        self.changed_s = float("-inf")  # when that last changed
        self._heartbeat_s = 0.0
        self._drops_s = 0.0

    def request(self) -> None:
        """A ground station asked (MAV_CMD_REQUEST_MESSAGE HEARTBEAT): both at once."""
        self._drops_s = self._heartbeat_s = float("-inf")

    def due(self, now_s: float, mode: int, armed: bool) -> Due:
        """What is due at ``now_s`` for an fc in ``mode``, ``armed`` or not (taken as sent)."""
        drops = now_s - self._drops_s >= DROPS_PERIOD_S
        if drops:
            self._drops_s = now_s
        if (mode, armed) != self.announced:
            self.announced, self.changed_s = (mode, armed), now_s
            self._heartbeat_s = float("-inf")  # announce the change at once
        heartbeat = now_s - self._heartbeat_s >= self.heartbeat_period_s
        if heartbeat:
            self._heartbeat_s = now_s
        return Due(drops, heartbeat)
