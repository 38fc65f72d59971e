"""``config/recorder.toml``'s schema, apart from the recorder (which imports Rerun) so that
``tandem-gcs up`` checks it before starting anything, fast."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from common.config import load_config, param


@dataclass(frozen=True)
class RecorderConfig:
    """``config/recorder.toml``."""

    out_dir: str = param(doc="default output directory (relative to the working directory)")
    trail_points: int = param(units="points", ge=2, doc="payload trail length in the 3D scene")
    thrust_arrow_m_per_n: float = param(units="m/N", gt=0, doc="thrust arrow length per newton")
    quad_box_height_m: float = param(units="m", gt=0, doc="height of each quad's box")
    heartbeat_rate_hz: float = param(units="Hz", gt=0, doc="recorder HEARTBEAT rate")
    batch_s: float = param(units="s", gt=0, le=1.0, doc="writer batch window")
    segment_s: float = param(units="s", gt=0, le=10.0, doc="segment length (lost at a kill -9)")
    compact_segments: int = param(units="segments", ge=2, doc="compacted in the background")
    queue_max_messages: int = param(units="messages", ge=100, doc="bounded writer queue")
    hold_max_messages: int = param(units="messages", ge=100, doc="held between flight files")
    flight_tail_s: float = param(units="s", ge=0, doc="written after the mission ends")
    stop_drain_s: float = param(units="s", gt=0, doc="SIGTERM: drain at most this long")
    drops_period_s: float = param(units="s", gt=0, doc="TANDEM_BUS_DROPS at most this often")
    nice: int = param(ge=0, le=19, doc="CPU priority lowered by this at start")


def load_recorder_config(config_dir: str | Path) -> RecorderConfig:
    return load_config(Path(config_dir) / "recorder.toml", RecorderConfig)
