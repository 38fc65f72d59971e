"""The flight controller's failsafe flags as a value object (TANDEM_FAILSAFE bits), and
what raising them does.

Pure (no transport): the node holds one :class:`Failsafes`, replaces it on every change and
says so (STATUSTEXT) when :meth:`Failsafes.set` reports an edge. :func:`link_checks` is the
periodic check of the two links (simulator state, ground heartbeat), :func:`link_alarms`
their texts and the GCS loss's HOLD, :func:`state_age_check` the real-time DEADLINE
failsafe. Times are wall seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.commander import Commander
from flight.effects import Text, critical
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


def link_alarms(
    raised: list[int], quiet_s: float, hold_on_gcs_loss: bool, commander: Commander, payload_m,
    t_s: float,
) -> list[Text]:  # fmt: skip
    """The texts of the link failsafes just ``raised`` (``quiet_s``: since the last state);
    a lost GCS during a mission falls back to HOLD when ``hold_on_gcs_loss`` (fc.toml)."""
    texts = []
    if STATE_LOST in raised:
        texts.append(critical(f"fc: no state for {quiet_s:.1f}s: keeping last command"))
    if GCS_LOST in raised:
        acted = hold_on_gcs_loss and commander.fall_back_to_hold(payload_m, t_s)
        texts.append(critical("fc: GCS heartbeat lost: " + ("HOLD" if acted else "continuing")))
    return texts


def state_age_check(
    failsafes: Failsafes, age_s: float, limit_s: float, flying: bool, commander: Commander,
    payload_m, t_s: float,
) -> tuple[Failsafes, Text | None]:  # fmt: skip
    """Real time: the command just sent answers a state received ``age_s`` ago; past
    ``limit_s`` while ``flying`` (armed, the simulator running) the delay has grown beyond
    what predicting to the command's time makes up for (a starved or stalled fc): DEADLINE,
    a running mission falls back to HOLD; cleared by the next timely command. (The wall time
    from receipt, not the sim's clock: a sim behind the wall clock is no delay.) The new
    failsafes and the text of an edge."""
    late = flying and age_s > limit_s
    failsafes, changed = failsafes.set(STATE_LATE, late)
    if not changed:
        return failsafes, None
    if not late:
        return failsafes, Text(mav.MAV_SEVERITY_NOTICE, "fc: states on time again")
    acted = commander.fall_back_to_hold(payload_m, t_s)
    kept = "HOLD" if acted else "mode kept"
    return failsafes, critical(f"fc: state {age_s:.2f} s old (limit {limit_s:.2f} s): {kept}")
