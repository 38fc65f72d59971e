"""PX4's flight-mode encoding (custom_mode = sub_mode << 24 | main_mode << 16) and how tandem's
modes appear in it. Pure: no transport (the dialect only for its enum values).

tandem HOLD = AUTO.LOITER (4/3), MISSION = AUTO.MISSION (4/4), a streamed go-to = OFFBOARD (6),
a one-shot go-to (DO_REPOSITION) = AUTO.LOITER, as PX4 reports a reposition.
"""

from __future__ import annotations

from dataclasses import dataclass

from messages.vocabulary import Mode

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
MAIN_STABILIZED = 7
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION = 1, 2, 3, 4
SUB_AUTO_RTL, SUB_AUTO_LAND = 5, 6

# MAV_MODE_FLAG bits (common.xml), kept here so the pure core needs no pymavlink
FLAG_CUSTOM_MODE_ENABLED = 1
FLAG_AUTO_ENABLED = 4
FLAG_GUIDED_ENABLED = 8
FLAG_STABILIZE_ENABLED = 16
FLAG_SAFETY_ARMED = 128

NAMES = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_ACRO, 0): "ACRO",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
    (MAIN_STABILIZED, 0): "STABILIZED",
    (MAIN_AUTO, SUB_AUTO_READY): "AUTO.READY",
    (MAIN_AUTO, SUB_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (MAIN_AUTO, SUB_AUTO_LOITER): "AUTO.LOITER",
    (MAIN_AUTO, SUB_AUTO_MISSION): "AUTO.MISSION",
    (MAIN_AUTO, SUB_AUTO_RTL): "AUTO.RTL",
    (MAIN_AUTO, SUB_AUTO_LAND): "AUTO.LAND",
}


@dataclass(frozen=True)
class Px4Mode:
    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode (uint32)."""
        return (self.sub << 24) | (self.main << 16)

    @property
    def name(self) -> str:
        return NAMES.get((self.main, self.sub), f"{self.main}/{self.sub}")

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        return cls((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


LOITER = Px4Mode(MAIN_AUTO, SUB_AUTO_LOITER)
TAKEOFF = Px4Mode(MAIN_AUTO, SUB_AUTO_TAKEOFF)
LAND = Px4Mode(MAIN_AUTO, SUB_AUTO_LAND)
RTL = Px4Mode(MAIN_AUTO, SUB_AUTO_RTL)
MISSION = Px4Mode(MAIN_AUTO, SUB_AUTO_MISSION)
OFFBOARD = Px4Mode(MAIN_OFFBOARD)


def requested_mode(param1: float, param2: float, param3: float) -> Px4Mode | None:
    """The PX4 mode a MAV_CMD_DO_SET_MODE asks for (param1 base mode, param2 main, param3 sub);
    None without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or with non-integer modes."""
    if not int(param1) & FLAG_CUSTOM_MODE_ENABLED:
        return None
    if param2 != round(param2) or param3 != round(param3):
        return None
    main, sub = round(param2), round(param3)
    if main != MAIN_AUTO:
        sub = 0  # PX4 ignores the sub mode outside AUTO
    return Px4Mode(main, sub)


def reported_mode(
    tandem_mode: Mode | int,
    armed: bool,
    offboard: bool,
    mission_selected: bool,
    landing: bool = False,
    auto: Px4Mode | None = None,
) -> Px4Mode:
    """The PX4 mode to report for the fc's TANDEM_MODE.

    ``offboard``: a client selected OFFBOARD and streams setpoints; ``mission_selected``: a
    mission was selected while disarmed (starts on arm); ``landing``: the fc flies back to the
    start pose to disarm there (tandem's land: a GOTO); ``auto``: the AUTO mode (TAKEOFF, RTL)
    whose go-tos the bridge has the fc fly (bridge/auto_modes.py)."""
    if tandem_mode == Mode.MISSION or (not armed and mission_selected):
        return MISSION
    if auto is not None and armed:
        return auto
    if landing and armed and tandem_mode == Mode.GOTO:
        return LAND
    if offboard and armed and tandem_mode in (Mode.GOTO, Mode.HOLD):
        return OFFBOARD
    return LOITER


def base_mode(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode PX4 sends with ``mode``."""
    flags = FLAG_CUSTOM_MODE_ENABLED
    if mode.main in (MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL):
        flags |= FLAG_AUTO_ENABLED * (mode.main == MAIN_AUTO) | FLAG_GUIDED_ENABLED
        flags |= FLAG_STABILIZE_ENABLED
    if armed:
        flags |= FLAG_SAFETY_ARMED
    return flags


def tandem_mode_params(mode: int) -> tuple:
    """DO_SET_MODE's seven params asking the fc for TANDEM_MODE ``mode`` (custom mode)."""
    return (float(FLAG_CUSTOM_MODE_ENABLED), float(mode), 0.0, 0.0, 0.0, 0.0, 0.0)
