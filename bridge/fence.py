"""The geofence a client uploads (mission protocol, mission_type FENCE), as PX4 keeps it. Pure.

Items: NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 = the polygon's vertex count,
consecutive items form one polygon) and NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (param1 =
radius m), in global frames. Horizontal only (no altitude limits, as PX4's polygons). A point
is allowed when it is inside at least one inclusion zone (if any) and outside every exclusion
zone. The simulator's box (sim.toml) stays in force as well: the vehicle flies only where
both allow. World frame z up, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bridge.geo import HomeProjection
from bridge.mission_plan import GLOBAL_FRAMES, Item, PlanError
from common.geofence import Fence as Box
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup

POLYGONS = {
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,  # value: inclusion
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
}
CIRCLES = {
    mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
    mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False,
}


@dataclass(frozen=True)
class Zone:
    """A polygon (``vertices`` (n, 2) world x, y) or a circle (``center`` (2,), ``radius_m``)."""

    inclusion: bool
    vertices: np.ndarray | None = None
    center: np.ndarray | None = None
    radius_m: float = 0.0

    def contains(self, xy) -> bool:
        p = np.asarray(xy, float)
        if self.vertices is None:
            return float(np.linalg.norm(p - self.center)) <= self.radius_m
        inside = False
        v = self.vertices
        for i in range(len(v)):  # ray casting along +x
            (x1, y1), (x2, y2) = v[i], v[(i + 1) % len(v)]
            if (y1 > p[1]) != (y2 > p[1]):
                x_cross = x1 + (p[1] - y1) * (x2 - x1) / (y2 - y1)
                if p[0] < x_cross:
                    inside = not inside
        return inside

    def crossings(self, a, b) -> list[float]:
        """Fractions t of the segment ``a`` -> ``b`` (2,) where it meets the zone's boundary."""
        d = np.asarray(b, float) - np.asarray(a, float)
        if self.vertices is None:
            f = np.asarray(a, float) - self.center
            qa, qb, qc = float(d @ d), 2.0 * float(f @ d), float(f @ f) - self.radius_m**2
            disc = qb * qb - 4.0 * qa * qc
            if qa == 0.0 or disc < 0.0:
                return []
            root = math.sqrt(disc)
            return [(-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa)]
        out = []
        v = self.vertices
        for i in range(len(v)):
            p, e = v[i], v[(i + 1) % len(v)] - v[i]
            den = d[0] * e[1] - d[1] * e[0]
            if den == 0.0:
                continue  # parallel: an end or a piece's middle shows whether it is inside
            w = p - np.asarray(a, float)
            t = (w[0] * e[1] - w[1] * e[0]) / den
            u = (w[0] * d[1] - w[1] * d[0]) / den
            if 0.0 <= u <= 1.0:
                out.append(float(t))
        return out


@dataclass(frozen=True)
class Fence:
    zones: list[Zone] = field(default_factory=list)

    def allows(self, point_m) -> bool:
        """Whether world point ``point_m`` (3,) is inside the uploaded fence (always, if none)."""
        xy = np.asarray(point_m, float)[:2]
        inclusions = [z for z in self.zones if z.inclusion]
        if inclusions and not any(z.contains(xy) for z in inclusions):
            return False
        return not any(z.contains(xy) for z in self.zones if not z.inclusion)

    def target_error(self, target_m, box: Box, x_min_m: float) -> str:
        """Why go-to target ``target_m`` (3,) may not be flown, or "": outside the simulator's
        box less the margin (``box``; non-finite counts as outside), below the payload x bound
        ``x_min_m``, or outside this fence."""
        t = np.asarray(target_m, float)
        if box.outside(t)[0]:
            return f"outside the geofence: target {np.round(t, 2).tolist()} m"
        if t[0] < x_min_m:
            return f"below the payload x bound: target x {t[0]:.2f} m"
        if not self.allows(t):
            return f"outside the uploaded geofence: target {np.round(t, 2).tolist()} m"
        return ""

    def path_error(self, start_m, targets_m) -> str:
        """Why the straight legs from ``start_m`` through ``targets_m`` (world, m) leave this
        fence (where they first do), or "" if they stay inside it."""
        if not self.zones:
            return ""
        path = [np.asarray(start_m, float), *targets_m]
        for a, b in zip(path[:-1], path[1:], strict=True):
            point = self.first_outside_on_leg(a, b)
            if point is not None:
                return f"leaves the uploaded geofence at {np.round(point, 2).tolist()} m"
        return ""

    def first_outside_on_leg(self, start_m, end_m) -> np.ndarray | None:
        """The first point (3,) of the straight leg ``start_m`` -> ``end_m`` (world, m) the
        fence does not allow after it was inside, or None: the leg is cut where it crosses any
        zone's boundary, and each end and each piece's middle is checked (exact for polygons
        and circles, overlapping inclusion zones included; a piece outside is reported by its
        middle). A leg that starts outside (flying back in) is checked from where it enters."""
        a, b = np.asarray(start_m, float), np.asarray(end_m, float)
        cuts = {0.0, 1.0}
        for zone in self.zones:
            cuts.update(t for t in zone.crossings(a[:2], b[:2]) if 0.0 < t < 1.0)
        ts = sorted(cuts)
        probes = [0.0] + [(t0 + t1) / 2 for t0, t1 in zip(ts[:-1], ts[1:], strict=True)] + [1.0]
        entered = False
        for t in probes:
            point = a + t * (b - a)
            if self.allows(point):
                entered = True
            elif entered or t == 1.0:
                return point
        return None


def _xy(item: Item, home: HomeProjection) -> np.ndarray:
    if item.frame not in GLOBAL_FRAMES:
        raise PlanError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {item.seq}: frame")
    north, east = home.to_local(item.x * 1e-7, item.y * 1e-7)
    return ned_to_zup([north, east, 0.0])[:2]


def parse(items: list[Item], home: HomeProjection) -> Fence:
    """The fence of ``items``; raises PlanError (with its MAV_MISSION_RESULT) if malformed."""
    zones, i = [], 0
    while i < len(items):
        item = items[i]
        if item.command in CIRCLES:
            if not (math.isfinite(item.param1) and item.param1 > 0):
                raise PlanError(mav.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: radius")
            zones.append(Zone(CIRCLES[item.command], center=_xy(item, home), radius_m=item.param1))
            i += 1
        elif item.command in POLYGONS:
            n = round(item.param1) if math.isfinite(item.param1) else 0
            group = items[i : i + n]
            if n < 3 or len(group) < n or any(g.command != item.command for g in group):
                raise PlanError(
                    mav.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: vertex count {n}"
                )
            vertices = np.array([_xy(g, home) for g in group])
            zones.append(Zone(POLYGONS[item.command], vertices=vertices))
            i += n
        else:
            raise PlanError(
                mav.MAV_MISSION_UNSUPPORTED, f"fence item {item.seq}: command {item.command}"
            )
    return Fence(zones)
