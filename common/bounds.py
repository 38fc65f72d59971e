"""The paper's state bounds (``config/bounds.toml``): the MPC enforces them (softly), the
ground station and the recorder report and plot violations against the same numbers.

Angles are degrees in the file (``*_deg``) and radians through the ``*_rad`` properties.
Cable angles follow the paper's eq. (1): beta_1 lives near +45 deg, beta_2 near -45 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from common.config import load_file, param


@dataclass(frozen=True)
class StateBounds:
    """x_P >= payload_x_min_m; alpha in [min, max]; beta_1 in [min, max], beta_2 in [-max, -min]."""

    payload_x_min_m: float = param(units="m", doc="x_P >= this (the paper prints x <= -0.5)")
    alpha_min_deg: float = param(units="deg", gt=0, lt=180, doc="lower cable alpha")
    alpha_max_deg: float = param(units="deg", gt=0, lt=180, doc="upper cable alpha")
    beta_abs_min_deg: float = param(units="deg", ge=0, lt=90, doc="lower |beta|")
    beta_abs_max_deg: float = param(units="deg", gt=0, lt=90, doc="upper |beta|")

    def __post_init__(self) -> None:
        if self.alpha_min_deg >= self.alpha_max_deg:
            raise ValueError("alpha_min_deg must be below alpha_max_deg")
        if self.beta_abs_min_deg >= self.beta_abs_max_deg:
            raise ValueError("beta_abs_min_deg must be below beta_abs_max_deg")

    @property
    def alpha_min_rad(self) -> float:
        return math.radians(self.alpha_min_deg)

    @property
    def alpha_max_rad(self) -> float:
        return math.radians(self.alpha_max_deg)

    @property
    def beta_abs_min_rad(self) -> float:
        return math.radians(self.beta_abs_min_deg)

    @property
    def beta_abs_max_rad(self) -> float:
        return math.radians(self.beta_abs_max_deg)


def load_bounds(config_dir: str | Path | None = None) -> StateBounds:
    """Load ``bounds.toml`` from ``config_dir`` (default: the project config directory)."""
    return load_file(config_dir, "bounds.toml", StateBounds)
