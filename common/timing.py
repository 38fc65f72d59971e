"""The stack's clock settings, shared by tandem-sim and tandem-fc (``config/timing.toml``).

One control period drives everything: the controller ticks at 1 / ``control_period_s``
and in lockstep the simulator integrates exactly one period per command.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from common.config import load_file, param


@dataclass(frozen=True)
class TimingConfig:
    """How simulator time relates to wall time."""

    control_period_s: float = param(
        0.2, units="s", gt=0, le=1.0, doc="controller tick period; one lockstep step"
    )
    mode: Literal["lockstep", "realtime"] = param(
        "lockstep", doc="lockstep: the sim waits for each tick's command; realtime: wall clock"
    )
    speed_factor: float = param(
        0.0, ge=0, doc="lockstep pacing: 0 = as fast as possible, k = k x wall clock"
    )

    @property
    def control_period_us(self) -> int:
        return round(self.control_period_s * 1e6)


def load_timing(config_dir: str | Path | None = None) -> TimingConfig:
    """Load ``timing.toml`` from ``config_dir`` (default: the project config directory)."""
    return load_file(config_dir, "timing.toml", TimingConfig)
