"""SET_POSITION_TARGET_LOCAL_NED for tandem-fc: a go-to of the payload, checked against
the box and the uploaded geofence, carried out on the commander. Pure (no transport); world
frame z up, m, sim s."""

from __future__ import annotations

import numpy as np

from flight.commander import Commander
from flight.effects import Text, info, refusal
from flight.fence_guard import FenceGuard
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup

POSITION_IGNORE_BITS = 0b111  # SET_POSITION_TARGET type_mask bits: ignore x, y, z


def fly_to(
    msg, sysid: int, compid: int, commander: Commander, fence: FenceGuard, payload_m, t_s: float
) -> Text | None:
    """Carry out the setpoint ``msg`` for vehicle (sysid, compid) with the payload at
    ``payload_m`` (3,) at ``t_s``; the text to say (a refusal, or the new go-to; None: none,
    or addressed to someone else). A leg that leaves the fence from the reference's present
    point is refused (from outside: checked from where it enters)."""
    if msg.target_system != sysid or msg.target_component not in (0, compid):
        return None
    if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or msg.type_mask & POSITION_IGNORE_BITS:
        return refusal("fc: only absolute MAV_FRAME_LOCAL_NED position setpoints are supported")
    target = ned_to_zup([msg.x, msg.y, msg.z])
    where = np.round(target, 3).tolist()
    error = fence.target_error(commander.reference_position(payload_m, t_s), target)
    if error:
        return refusal(f"fc: GOTO {where} refused: {error}")
    verdict = commander.goto(target, payload_m, t_s)
    if not verdict.accepted:
        return refusal(f"fc: {verdict.text}")
    return None if verdict.unchanged else info(f"fc: GOTO {where}")
