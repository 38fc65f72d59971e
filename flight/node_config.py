"""Settings of the tandem-fc process shell (``config/fc.toml``); control law settings are in
``flight/config.py``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from common.config import load_file, param


@dataclass(frozen=True)
class FlightNodeConfig:
    heartbeat_rate_hz: float = param(1.0, units="Hz", gt=0, doc="HEARTBEAT rate")
    state_timeout_ticks: int = param(2, units="ticks", ge=1, doc="STATE_LOST after this many")
    gcs_heartbeat_timeout_s: float = param(3.0, units="s", gt=0, doc="GCS lost after this")
    gcs_loss_action: Literal["hold", "continue"] = param("hold", doc="mission on GCS loss")
    goto_speed_m_s: float = param(0.2, units="m/s", gt=0, doc="mean go-to speed")
    mission_item_timeout_s: float = param(0.25, units="s", gt=0, doc="item re-request timeout")
    mission_max_retries: int = param(8, ge=1, doc="re-requests before an upload is cancelled")
    realtime_min_lead_s: float = param(
        0.08,
        units="s",
        ge=0,
        lt=1,
        doc="real time: least time from a state to its command's effect",
    )
    realtime_max_state_age_s: float = param(
        0.4,
        units="s",
        gt=0,
        lt=1,
        doc="real time: a command answering a state received longer ago (a starved or stalled "
        "fc) raises the DEADLINE failsafe and a running mission falls back to HOLD",
    )


def load_node_config(config_dir: str | Path | None = None) -> FlightNodeConfig:
    return load_file(config_dir, "fc.toml", FlightNodeConfig)
