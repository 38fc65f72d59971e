"""Local NED (m) <-> WGS84 (deg) about a home point: the azimuthal equidistant projection PX4
uses for its local frame (spherical earth, radius 6 371 000 m). Pure.

World z-up (tandem) -> NED is messages.frames' map; altitude up = -down.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_000.0


class HomeProjection:
    """Projection about ``(lat0_deg, lon0_deg)``, altitude ``alt0_m`` AMSL at local down = 0."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float):
        self.lat0_deg, self.lon0_deg, self.alt0_m = lat0_deg, lon0_deg, alt0_m
        self._lat0 = math.radians(lat0_deg)
        self._lon0 = math.radians(lon0_deg)
        self._sin0, self._cos0 = math.sin(self._lat0), math.cos(self._lat0)

    def to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat_deg, lon_deg) of a local north/east offset."""
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c == 0.0:
            return self.lat0_deg, self.lon0_deg
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * self._sin0 + x * sin_c * self._cos0 / c)
        lon = self._lon0 + math.atan2(y * sin_c, c * self._cos0 * cos_c - x * self._sin0 * sin_c)
        return math.degrees(lat), math.degrees(lon)

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north_m, east_m) of a global position."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_dlon = math.cos(lon - self._lon0)
        arg = max(-1.0, min(1.0, self._sin0 * sin_lat + self._cos0 * cos_lat * cos_dlon))
        c = math.acos(arg)
        k = 1.0 if c == 0.0 else c / math.sin(c)
        north = k * (self._cos0 * sin_lat - self._sin0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
        east = k * cos_lat * math.sin(lon - self._lon0) * EARTH_RADIUS_M
        return north, east

    def altitude_amsl(self, down_m: float) -> float:
        """Altitude AMSL (m) of a local down coordinate."""
        return self.alt0_m - down_m
