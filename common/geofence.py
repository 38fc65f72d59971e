"""The simulator's geofence box and the box a payload reference must stay in. Pure (numpy only).

The box is ``sim.toml [divergence]`` ``geofence_min_m`` / ``geofence_max_m`` (the simulator
ends a flight when any body leaves it); a payload reference keeps ``reach.toml``
``geofence_margin_m`` inside it (the quads fly above and beside the payload): one margin for
the ground's checks, the fc's and the bridge's. World frame z up, m.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from common.config import ConfigError, build, config_path, param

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
