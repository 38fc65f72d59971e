"""Timed payload waypoints <-> MISSION_ITEM_INT (MAV_CMD_TANDEM_TIMED_WAYPOINT), in one place.

Wire: frame MAV_FRAME_LOCAL_NED; x, y = north, east in m * 1e4 (int32, 0.1 mm
steps, +-214 km); z = down in m (float32); param1 = time from mission start, s
(float32: 31 µs steps at 500 s); param2..4 = payload velocity north, east, down,
m/s. The internal z-up frame maps through :mod:`messages.frames`.
"""

from __future__ import annotations

import numpy as np

from messages.dialect import mavlink
from messages.frames import ned_to_zup, zup_to_ned

XY_SCALE = 1e4
"""MISSION_ITEM_INT.x/y units per metre (local frames)."""
_INT32_MAX = 2**31 - 1


def encode_waypoints(
    times_s,
    positions_zup,
    velocities_zup,
    target_system: int,
    target_component: int,
) -> list[mavlink.MAVLink_mission_item_int_message]:
    """MISSION_ITEM_INT items 0..n-1 for n timed waypoints.

    times_s (n,) s from mission start, >= 0 and strictly increasing;
    positions_zup, velocities_zup (n, 3) payload position m / velocity m/s, world z-up.
    """
    t = np.asarray(times_s, dtype=float)
    p = np.asarray(positions_zup, dtype=float)
    v = np.asarray(velocities_zup, dtype=float)
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 1 or p.shape != (n, 3) or v.shape != (n, 3):
        raise ValueError(
            f"need times (n,), positions (n, 3), velocities (n, 3); got {t.shape}, {p.shape}, {v.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("waypoints must be finite")
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise ValueError("waypoint times must be >= 0 and strictly increasing")
    p_ned = zup_to_ned(p)
    v_ned = zup_to_ned(v)
    xy = np.rint(p_ned[:, :2] * XY_SCALE)
    if np.any(np.abs(xy) > _INT32_MAX):
        raise ValueError("waypoint position out of the int32 range of MISSION_ITEM_INT x/y")
    return [
        mavlink.MAVLink_mission_item_int_message(
            target_system=target_system,
            target_component=target_component,
            seq=i,
            frame=mavlink.MAV_FRAME_LOCAL_NED,
            command=mavlink.MAV_CMD_TANDEM_TIMED_WAYPOINT,
            current=0,
            autocontinue=1,
            param1=float(t[i]),
            param2=float(v_ned[i, 0]),
            param3=float(v_ned[i, 1]),
            param4=float(v_ned[i, 2]),
            x=int(xy[i, 0]),
            y=int(xy[i, 1]),
            z=float(p_ned[i, 2]),
            mission_type=mavlink.MAV_MISSION_TYPE_MISSION,
        )
        for i in range(n)
    ]


def decode_waypoint(item) -> tuple[float, np.ndarray, np.ndarray]:
    """(t_s, position_zup (3,) m, velocity_zup (3,) m/s) of one MISSION_ITEM_INT.

    Raises ValueError for another command or frame.
    """
    if item.get_type() != "MISSION_ITEM_INT":
        raise ValueError(f"expected MISSION_ITEM_INT, got {item.get_type()}")
    if item.command != mavlink.MAV_CMD_TANDEM_TIMED_WAYPOINT:
        raise ValueError(f"item {item.seq}: command {item.command} is not a timed waypoint")
    if item.frame != mavlink.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"item {item.seq}: frame {item.frame} is not MAV_FRAME_LOCAL_NED")
    p_ned = np.array([item.x / XY_SCALE, item.y / XY_SCALE, item.z])
    v_ned = np.array([item.param2, item.param3, item.param4])
    return float(item.param1), ned_to_zup(p_ned), ned_to_zup(v_ned)
