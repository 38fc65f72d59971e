"""The geofence a client uploads (mission protocol, mission_type FENCE), as the bridge passes
it on to the fc and checks its own clients' requests against it. Pure.

Items (messages/fence.py): inclusion / exclusion polygons and circles in global frames,
projected about the bridge's home. The fc stores and enforces the fence (flight/fence_guard.py):
the bridge uploads it there in MAV_FRAME_LOCAL_NED and answers the client with the fc's
MISSION_ACK. Before it sends a request to the fc, the bridge checks it against the same fence
(common.geofence.UploadedFence: inside one of the inclusion zones, outside every exclusion
zone, as PX4) so that a client's command gets its COMMAND_ACK and reason at once; the simulator's box
stays in force as well. World frame z up, m.
"""

from __future__ import annotations

import numpy as np

from bridge.geo import HomeProjection
from bridge.mission_plan import GLOBAL_FRAMES, Item, PlanError
from common.geofence import Fence as Box
from common.geofence import UploadedFence, Zone
from messages.dialect import mavlink as mav
from messages.fence import FenceItemError, zones_of
from messages.frames import ned_to_zup


def parse(items: list[Item], home: HomeProjection) -> tuple[Zone, ...]:
    """The zones of ``items``; raises PlanError (with its MAV_MISSION_RESULT) if malformed."""

    def xy(item: Item) -> np.ndarray:
        if item.frame not in GLOBAL_FRAMES:
            raise FenceItemError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {item.seq}: frame")
        north, east = home.to_local(item.x * 1e-7, item.y * 1e-7)
        return ned_to_zup([north, east, 0.0])[:2]

    try:
        return zones_of(items, xy)
    except FenceItemError as exc:
        raise PlanError(exc.result, str(exc)) from None


def target_error(fence: UploadedFence, target_m, box: Box, x_min_m: float) -> str:
    """Why go-to target ``target_m`` (3,) may not be flown, or "": outside the simulator's box
    less the margin (``box``; non-finite counts as outside), below the payload x bound
    ``x_min_m``, or outside the uploaded ``fence``."""
    t = np.asarray(target_m, float)
    if box.outside(t)[0]:
        return f"outside the geofence: target {np.round(t, 2).tolist()} m"
    if t[0] < x_min_m:
        return f"below the payload x bound: target x {t[0]:.2f} m"
    if not fence.allows(t):
        return f"outside the uploaded geofence: target {np.round(t, 2).tolist()} m"
    return ""
