"""The ground-station loss failsafe on the UDP side, as PX4's NAV_DLL_ACT / COM_DL_LOSS_T. Pure.

The bridge, not the fc, watches the UDP ground stations: a GCS HEARTBEAT that a link admitted
(on a signing link: signed with its key; with an allowlist: from a listed sender; on an open
loopback link: any local sender, as for commands) refreshes it. Once a ground station was
heard, a silence of ``timeout_s`` (wall clock) is a loss, reported once; hearing one again is a
regain. What the vehicle then does is bridge/vehicle.py's: :data:`ACTIONS` maps PX4's values
to tandem commands; 0 (PX4's default) does nothing. UDP heartbeats are not relayed to the bus, so no UDP
sender can hold off the fc's own GCS-loss failsafe of the bus ground station (config/fc.toml).
"""

from __future__ import annotations

DISABLED, HOLD, RETURN, LAND = 0, 1, 2, 3
ACTIONS = {DISABLED: "no action", HOLD: "AUTO.LOITER", RETURN: "AUTO.RTL", LAND: "AUTO.LAND"}
"""NAV_DLL_ACT values supported (PX4's 5 Terminate and 6 Disarm would drop the payload)."""


class DatalinkMonitor:
    """Last admitted GCS heartbeat and whether its loss was reported. Times: wall seconds."""

    def __init__(self) -> None:
        self.last_s: float | None = None
        self.lost = False

    def heard(self, now_s: float) -> bool:
        """A GCS HEARTBEAT at ``now_s``; True when it ends a reported loss."""
        self.last_s = now_s
        regained, self.lost = self.lost, False
        return regained

    def check(self, now_s: float, timeout_s: float) -> bool:
        """True once when a ground station heard before has been silent for ``timeout_s``."""
        if self.lost or self.last_s is None or now_s - self.last_s <= timeout_s:
            return False
        self.lost = True
        return True
