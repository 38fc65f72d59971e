"""The simulator's geofence box, the box a payload reference must stay in, and the geofence a
ground station uploads. Pure (numpy only).

The box is ``sim.toml [divergence]`` ``geofence_min_m`` / ``geofence_max_m`` (the simulator
ends a flight when any body leaves it); a payload reference keeps ``reach.toml``
``geofence_margin_m`` inside it (the quads fly above and beside the payload): one margin for
the ground's checks, the fc's and the bridge's. The uploaded fence (:class:`UploadedFence`,
its zones decoded by :mod:`messages.fence`) is checked as PX4 checks it, with PX4's parameters
(:class:`FenceParams`, ``geofence.toml``); the fc enforces it together with the box. World
frame z up, m.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from common.config import ConfigError, build, config_path, load_config, param

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class GeofenceBox:
    """The simulator's box (``sim.toml [divergence]``, only these two keys)."""

    geofence_min_m: Vec3 = param(units="m", doc="lower corner, world")
    geofence_max_m: Vec3 = param(units="m", doc="upper corner, world")

    def __post_init__(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.geofence_min_m, self.geofence_max_m, strict=True)):
            if lo >= hi:
                raise ValueError(f"geofence_min_m[{i}] = {lo} must be below geofence_max_m[{i}]")

    def shrunk(self, margin_m: float) -> Fence:
        """The box less ``margin_m`` on every side; ValueError if that leaves no room."""
        lo = tuple(v + margin_m for v in self.geofence_min_m)
        hi = tuple(v - margin_m for v in self.geofence_max_m)
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"the geofence less a margin of {margin_m} m leaves no room")
        return Fence((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]))


@dataclass(frozen=True)
class Fence:
    """The box the payload reference must stay in: the sim's geofence shrunk by the margin."""

    min_m: Vec3
    max_m: Vec3

    def outside(self, points: ArrayLike) -> np.ndarray:
        """(n,) bool: which of ``points`` (n, 3) m are outside (NaN counts as outside)."""
        p = np.asarray(points, float).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            inside = np.all((p >= self.min_m) & (p <= self.max_m), axis=1)
        return ~inside


def load_box(config_dir: str | os.PathLike[str] | None = None) -> GeofenceBox:
    """The box of ``sim.toml`` in ``config_dir``; ConfigError naming the file and key."""
    path = config_path(config_dir, "sim.toml")
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    table = raw.get("divergence", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: divergence: expected a table")
    picked = {k: table[k] for k in ("geofence_min_m", "geofence_max_m") if k in table}
    return build(GeofenceBox, picked, str(path), "divergence.")


# ---------------------------------------------------------------- the uploaded geofence
GF_ACTIONS = {0: "none", 1: "warning", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
"""PX4's GF_ACTION values (navigator/geofence_params.yaml; default 2, hold)."""


@dataclass(frozen=True)
class FenceParams:
    """``config/geofence.toml``: PX4's geofence parameters, the fc's at start (the bridge serves
    them as GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST and changes them in the running fc)."""

    action: int = param(
        2, ge=0, le=5, doc="GF_ACTION: 0 none 1 warning 2 hold 3 return 4 terminate 5 land"
    )
    max_hor_dist_m: float = param(0.0, units="m", ge=0, doc="GF_MAX_HOR_DIST from home (0: off)")
    max_ver_dist_m: float = param(0.0, units="m", ge=0, doc="GF_MAX_VER_DIST above home (0: off)")


def load_fence_params(config_dir: str | os.PathLike[str] | None = None) -> FenceParams:
    """``geofence.toml`` of ``config_dir``; ConfigError naming the file and key."""
    return load_config(config_path(config_dir, "geofence.toml"), FenceParams)


@dataclass(frozen=True)
class Zone:
    """One uploaded zone, world x, y (m): a polygon (``vertices`` (n, 2)) or a circle
    (``center`` (2,), ``radius_m``); ``inclusion`` (stay inside) or exclusion (stay out)."""

    inclusion: bool
    vertices: np.ndarray | None = None
    center: np.ndarray | None = None
    radius_m: float = 0.0

    def contains(self, xy: ArrayLike) -> bool:
        """Whether world ``xy`` (2,) m is inside (even-odd ray casting for polygons)."""
        p = np.asarray(xy, float)
        if self.vertices is None:
            return float(np.linalg.norm(p - self.center)) <= self.radius_m
        inside = False
        v = self.vertices
        for i in range(len(v)):
            (x1, y1), (x2, y2) = v[i], v[(i + 1) % len(v)]
            if (y1 > p[1]) != (y2 > p[1]):
                if p[0] < x1 + (p[1] - y1) * (x2 - x1) / (y2 - y1):
                    inside = not inside
        return inside

    def crossings(self, a: ArrayLike, b: ArrayLike) -> list[float]:
        """Fractions t of the segment ``a`` -> ``b`` (2,) where it meets the zone's boundary."""
        a, d = np.asarray(a, float), np.asarray(b, float) - np.asarray(a, float)
        if self.vertices is None:
            f = a - self.center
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
            w = p - a
            t = (w[0] * e[1] - w[1] * e[0]) / den
            u = (w[0] * d[1] - w[1] * d[0]) / den
            if 0.0 <= u <= 1.0:
                out.append(float(t))
        return out

    def inside_box(self, box: Fence) -> bool:
        """Whether the whole zone lies inside ``box`` horizontally."""
        lo, hi = np.asarray(box.min_m[:2]), np.asarray(box.max_m[:2])
        if self.vertices is None:
            c, r = np.asarray(self.center, float), self.radius_m
            return bool(np.all(c - r >= lo) and np.all(c + r <= hi))
        return bool(np.all(self.vertices >= lo) and np.all(self.vertices <= hi))


BREACH_NONE, BREACH_ALTITUDE, BREACH_BOUNDARY = "none", "altitude", "boundary"


@dataclass(frozen=True)
class UploadedFence:
    """An uploaded geofence as PX4 checks it (navigator/geofence.cpp): a point passes when it
    is inside at least one inclusion zone (if there is any) and outside every exclusion zone,
    horizontally (zones have no altitude), within ``max_hor_dist_m`` of ``home_m`` and below
    ``max_ver_dist_m`` above it (0: off; PX4's GF_MAX_HOR_DIST, GF_MAX_VER_DIST, checked
    apart from the zones). No zones and both limits off: every point passes. World frame z up,
    m."""

    zones: tuple[Zone, ...] = ()
    home_m: Vec3 = (0.0, 0.0, 0.0)
    max_hor_dist_m: float = 0.0
    max_ver_dist_m: float = 0.0

    @property
    def active(self) -> bool:
        return bool(self.zones) or self.max_hor_dist_m > 0 or self.max_ver_dist_m > 0

    def at_home(self, home_m: ArrayLike) -> UploadedFence:
        """This fence with its limits measured from ``home_m`` (3,) m, the start pose."""
        x, y, z = (float(v) for v in np.asarray(home_m, float))
        return replace(self, home_m=(x, y, z))

    def _home_circle(self) -> Zone | None:
        """GF_MAX_HOR_DIST as a circle about home (None: off)."""
        if self.max_hor_dist_m <= 0:
            return None
        return Zone(True, center=np.asarray(self.home_m[:2], float), radius_m=self.max_hor_dist_m)

    def zones_allow(self, xy_m: ArrayLike) -> bool:
        """Whether the uploaded zones allow horizontal point ``xy_m`` (2,): inside any inclusion
        zone (when there is one) and outside every exclusion zone."""
        xy = np.asarray(xy_m, float)
        inclusions = [z for z in self.zones if z.inclusion]
        if any(z.contains(xy) for z in self.zones if not z.inclusion):
            return False
        return not inclusions or any(z.contains(xy) for z in inclusions)

    def breach(self, point_m: ArrayLike) -> str:
        """BREACH_NONE, BREACH_ALTITUDE (above GF_MAX_VER_DIST) or BREACH_BOUNDARY (the zones
        or GF_MAX_HOR_DIST) for world point ``point_m`` (3,); non-finite is a boundary breach."""
        p = np.asarray(point_m, float)
        if not np.all(np.isfinite(p)):
            return BREACH_BOUNDARY
        if self.max_ver_dist_m > 0 and p[2] - self.home_m[2] >= self.max_ver_dist_m:
            return BREACH_ALTITUDE
        home = self._home_circle()
        if (home is not None and not home.contains(p[:2])) or not self.zones_allow(p[:2]):
            return BREACH_BOUNDARY
        return BREACH_NONE

    def allows(self, point_m: ArrayLike) -> bool:
        return self.breach(point_m) == BREACH_NONE

    def first_outside_on_leg(self, start_m: ArrayLike, end_m: ArrayLike) -> np.ndarray | None:
        """The first point (3,) of the straight leg ``start_m`` -> ``end_m`` (world, m) this
        fence does not allow after it was inside, or None. The leg is cut where it crosses a
        zone's boundary and each end and piece's middle is checked (exact for polygons,
        circles and the ceiling, which a straight leg passes only at an end). A leg that
        starts outside (flying back in) is checked from where it enters."""
        a, b = np.asarray(start_m, float), np.asarray(end_m, float)
        cuts = {0.0, 1.0}
        home = self._home_circle()
        for zone in (*self.zones, home) if home is not None else self.zones:
            cuts.update(t for t in zone.crossings(a[:2], b[:2]) if 0.0 < t < 1.0)
        if self.max_ver_dist_m > 0 and b[2] != a[2]:  # where the leg meets the ceiling
            t = (self.home_m[2] + self.max_ver_dist_m - a[2]) / (b[2] - a[2])
            if 0.0 < t < 1.0:
                cuts.add(float(t))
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

    def path_error(self, start_m: ArrayLike, targets_m: Iterable[ArrayLike]) -> str:
        """Why the straight legs from ``start_m`` through ``targets_m`` (world, m) leave this
        fence (where they first do), or "" if they stay inside it."""
        if not self.active:
            return ""
        path = [np.asarray(start_m, float), *(np.asarray(t, float) for t in targets_m)]
        for a, b in zip(path[:-1], path[1:], strict=True):
            point = self.first_outside_on_leg(a, b)
            if point is not None:
                return f"leaves the uploaded geofence at {np.round(point, 2).tolist()} m"
        return ""
