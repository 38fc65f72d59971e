"""A client's OFFBOARD setpoint stream (pure: the caller passes the monotonic clock in s).

SET_POSITION_TARGET_LOCAL_NED in, world z up out; what was last sent to the fc, so a stream
repeating its target sends it once; the stream's loss after COM_OF_LOSS_T."""

from __future__ import annotations

import enum
import math

import numpy as np

from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup, zup_to_ned

POSITION_IGNORE_BITS = 0b111  # SET_POSITION_TARGET type_mask: x, y, z ignored
POSITION_ONLY_MASK = 0b110111111000  # velocity, acceleration, yaw, yaw rate ignored
SETPOINT_MOVE_M = 1e-3  # a setpoint closer than this to the last one sent is the same target


class SetpointIn(enum.Enum):
    """What a received setpoint means."""

    BAD_FRAME = "not a LOCAL_NED position setpoint"  # the client is told
    NOT_FINITE = "not finite"  # dropped
    HELD = "kept for OFFBOARD"  # not flying offboard: the latest, for a later start
    SAME = "the target already sent"
    MOVE = "a new target to fly"


class OffboardSetpoints:
    """The latest client setpoint (world z up, m), when it came, and the last target sent."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s  # COM_OF_LOSS_T
        self.latest_m: np.ndarray | None = None
        self.rx_s = -math.inf
        self.sent_m: np.ndarray | None = None

    def receive(self, frame: int, type_mask: int, ned_m, now_s: float, flying: bool):
        """A SET_POSITION_TARGET_LOCAL_NED (``ned_m`` its x, y, z); ``flying``: armed in
        OFFBOARD. Returns (SetpointIn, the target world z up or None)."""
        if frame != mav.MAV_FRAME_LOCAL_NED or type_mask & POSITION_IGNORE_BITS:
            return SetpointIn.BAD_FRAME, None
        target = ned_to_zup(list(ned_m))
        if not np.all(np.isfinite(target)):
            return SetpointIn.NOT_FINITE, None
        self.latest_m, self.rx_s = target, now_s
        if not flying:
            return SetpointIn.HELD, target
        if self.sent_m is not None and np.linalg.norm(target - self.sent_m) < SETPOINT_MOVE_M:
            return SetpointIn.SAME, target  # the same target: the move goes on
        return SetpointIn.MOVE, target

    def fresh(self, now_s: float) -> bool:
        """A setpoint came within COM_OF_LOSS_T."""
        return now_s - self.rx_s <= self.timeout_s

    def target_message(self, target_m, sysid: int, compid: int):
        """SET_POSITION_TARGET_LOCAL_NED (position only) of a go-to to the fc; remembered as
        the last target sent."""
        self.sent_m = np.asarray(target_m, float).copy()
        x, y, z = map(float, zup_to_ned(target_m))
        return mav.MAVLink_set_position_target_local_ned_message(
            0, sysid, compid, mav.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            x, y, z, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
