"""The flight controller's failsafe flags as a value object (TANDEM_FAILSAFE bits).

Pure (no transport): the node holds one :class:`Failsafes`, replaces it on every change and
says so (STATUSTEXT) when :meth:`Failsafes.set` reports an edge. :func:`link_checks` is the
periodic check of the two links (simulator state, ground heartbeat). Times are wall seconds.
"""

from __future__ import annotations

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
