"""The flight controller's failsafe flags as a value object (TANDEM_FAILSAFE bits).

Pure (no transport): the node holds one :class:`Failsafes`, replaces it on every change and
says so (STATUSTEXT) when :meth:`Failsafes.set` reports an edge. :func:`link_checks` is the
periodic check of the two links (simulator state, ground heartbeat). Times are wall seconds.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

from messages.dialect import mavlink as mav

STATE_LOST = mav.TANDEM_FAILSAFE_STATE_LOST
GCS_LOST = mav.TANDEM_FAILSAFE_GCS_LOST
ESTIMATOR = mav.TANDEM_FAILSAFE_ESTIMATOR
STATE_LATE = mav.TANDEM_FAILSAFE_DEADLINE  # real time: a command answered a too old state


@dataclass(frozen=True)
class Failsafes:
    """Active failsafes as the TANDEM_FAILSAFE bitmask ``bits`` (0: none)."""

    bits: int = 0

    def has(self, flag: int) -> bool:
        return bool(self.bits & flag)

    def set(self, flag: int, active: bool) -> tuple[Failsafes, bool]:
        """(these failsafes with ``flag`` raised or cleared, whether that changed it)."""
        bits = self.bits | flag if active else self.bits & ~flag
        return Failsafes(bits), bits != self.bits

    def __bool__(self) -> bool:
        return self.bits != 0


def link_checks(
    failsafes: Failsafes,
    now_s: float,
    armed: bool,
    state_rx_s: float | None,
    gcs_rx_s: float | None,
    state_timeout_s: float,
    gcs_timeout_s: float,
) -> tuple[Failsafes, list[int]]:
    """Raise STATE_LOST (armed, no state for ``state_timeout_s``) and GCS_LOST (a GCS heard
    once, then silent for ``gcs_timeout_s``); returns the new failsafes and the flags newly
    raised, in that order. Clearing happens when the link is heard again (the node's job)."""
    raised = []
    state_quiet = armed and state_rx_s is not None and now_s - state_rx_s > state_timeout_s
    gcs_quiet = gcs_rx_s is not None and now_s - gcs_rx_s > gcs_timeout_s
    for flag, quiet in ((STATE_LOST, state_quiet), (GCS_LOST, gcs_quiet)):
        if quiet:
            failsafes, changed = failsafes.set(flag, True)
            if changed:
                raised.append(flag)
    return failsafes, raised


class StateAge:
    """Real time: how old a state is, s, measured on the wall clock the sim is paced by.

    For each state, wall time received - sim time is the sim's clock offset plus that state's
    delivery delay; the least of it over the last ``window_s`` of states (the freshest
    delivery) stands for the offset, and :meth:`age_s` is the rest: delivery delay plus the
    time since. Only states of a running sim count (a waiting one's time stands still). A sliding window, not the all-time least, so a sim that fell behind the wall
    clock (it does not catch up after a stall of its own) re-bases within ``window_s``.
    """

    def __init__(self, window_s: float):
        self.window_s = float(window_s)
        self._offsets: collections.deque[tuple[float, float]] = collections.deque()  # rising

    def observe(self, state_us: int, t_rx_s: float) -> None:
        """A state of sim time ``state_us`` received at wall time ``t_rx_s``."""
        offset = t_rx_s - state_us * 1e-6
        while self._offsets and self._offsets[-1][1] >= offset:
            self._offsets.pop()  # never the least again
        self._offsets.append((t_rx_s, offset))
        while self._offsets[0][0] < t_rx_s - self.window_s:
            self._offsets.popleft()

    def clear(self) -> None:
        """Forget the offset (the sim's time stopped running with the wall clock)."""
        self._offsets.clear()

    def age_s(self, state_us: int, now_s: float) -> float:
        """Age at wall time ``now_s`` of the state of sim time ``state_us`` (0 before any)."""
        if not self._offsets:
            return 0.0
        return now_s - state_us * 1e-6 - self._offsets[0][1]
