"""An uploaded geofence's items (mission_type FENCE) into zones, and zones onto the bus.

A ground station's fence items are NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 =
the polygon's vertex count; that many consecutive items of the same command form one polygon)
and NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (param1 = radius, m). :func:`zones_of` decodes
them with a coordinate function (global frames: tandem-mavlink projects them about its home);
on the bus the bridge uploads the same zones to the fc in MAV_FRAME_LOCAL_NED, x and y in
m * 1e4 as MISSION_ITEM_INT defines local frames (:func:`encode_zones`, :func:`decode_zones`).
Altitudes of items are not used (PX4's polygons have none). World frame z up, m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from common.geofence import Zone
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup, zup_to_ned

POLYGONS = {
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,  # value: inclusion
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
}
CIRCLES = {
    mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
    mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False,
}
LOCAL_SCALE = 1e4  # MISSION_ITEM_INT x, y in a local frame: m * 1e4
MAX_VERTICES = 64  # per polygon (PX4's limit, bounded so a bad count cannot run away)


class FenceItemError(ValueError):
    """A fence upload refused: ``result`` is the MAV_MISSION_RESULT, the text says why."""

    def __init__(self, result: int, text: str):
        super().__init__(text)
        self.result = result


def zones_of(items, xy_of: Callable[[Any], np.ndarray]) -> tuple[Zone, ...]:
    """The zones of fence ``items`` (MISSION_ITEM_INT-like: seq, frame, command, param1, x, y),
    ``xy_of(item)`` giving an item's world x, y (2,) m (raising FenceItemError for a frame it
    does not take); FenceItemError for a malformed fence."""
    zones, i = [], 0
    while i < len(items):
        item = items[i]
        if item.command in CIRCLES:
            if not (math.isfinite(item.param1) and item.param1 > 0):
                raise FenceItemError(
                    mav.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: radius"
                )
            zones.append(
                Zone(CIRCLES[item.command], center=xy_of(item), radius_m=float(item.param1))
            )
            i += 1
        elif item.command in POLYGONS:
            n = round(item.param1) if math.isfinite(item.param1) else 0
            group = items[i : i + n]
            if (
                not 3 <= n <= MAX_VERTICES
                or len(group) < n
                or any(g.command != item.command for g in group)
            ):
                raise FenceItemError(
                    mav.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: vertex count {n}"
                )
            zones.append(Zone(POLYGONS[item.command], vertices=np.array([xy_of(g) for g in group])))
            i += n
        else:
            raise FenceItemError(
                mav.MAV_MISSION_UNSUPPORTED, f"fence item {item.seq}: command {item.command}"
            )
    return tuple(zones)


def local_xy(item) -> np.ndarray:
    """World x, y (2,) m of a MAV_FRAME_LOCAL_NED item (x north, y east, m * 1e4)."""
    if item.frame != mav.MAV_FRAME_LOCAL_NED:
        raise FenceItemError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {item.seq}: frame")
    return ned_to_zup([item.x / LOCAL_SCALE, item.y / LOCAL_SCALE, 0.0])[:2]


def decode_zones(items) -> tuple[Zone, ...]:
    """The zones of a fence uploaded on the bus (MAV_FRAME_LOCAL_NED items)."""
    return zones_of(items, local_xy)


def encode_zones(zones, target_system: int, target_component: int) -> list:
    """MISSION_ITEM_INT (mission_type FENCE, MAV_FRAME_LOCAL_NED) for ``zones``, in order."""
    out: list = []

    def item(command: int, param1: float, xy) -> None:
        north, east, _ = zup_to_ned([float(xy[0]), float(xy[1]), 0.0])
        out.append(
            mav.MAVLink_mission_item_int_message(
                target_system, target_component, len(out), mav.MAV_FRAME_LOCAL_NED, command,
                0, 1, param1, 0, 0, 0, round(north * LOCAL_SCALE), round(east * LOCAL_SCALE),
                0.0, mav.MAV_MISSION_TYPE_FENCE,
            )
        )  # fmt: skip

    for zone in zones:
        if zone.vertices is None:
            command = next(c for c, inc in CIRCLES.items() if inc == zone.inclusion)
            item(command, zone.radius_m, zone.center)
        else:
            command = next(c for c, inc in POLYGONS.items() if inc == zone.inclusion)
            for vertex in zone.vertices:
                item(command, float(len(zone.vertices)), vertex)
    return out
