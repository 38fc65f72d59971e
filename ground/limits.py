"""Tracking limits (``config/limits.toml``) and the verdict of a completed flight.

``verdict(summary, limits)`` gives the first limit a flight's truth metrics break (None if
within all) and what broke (:data:`BROKE_KINDS`); the flight summary then reads
``Result.DEGRADED`` with ``limit`` and ``broke`` set, and ``fly``/``report`` exit 1.

The default controller is judged on the safety set and its tracking; ``[presets.paper]`` and
``[presets.held]`` (``load_limits(..., preset)``, the preset the stack flies) also on the
paper's alpha/beta bands, which their QPs hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from common.config import load_file, param
from ground.flight_result import FlightSummary


@dataclass(frozen=True)
class TrackingLimits:
    """What a completed flight must stay within (truth-sampled)."""

    rmse_clipped_last10_max_m: float = param(
        units="m", gt=0, doc="last-10-s RMSE against the x-clipped reference"
    )
    rmse_min_flight_s: float = param(
        units="s", ge=0, doc="flights shorter than this are not judged on the RMSE"
    )
    payload_x_excess_max_m: float = param(units="m", ge=0, doc="past bounds.toml payload_x_min_m")
    alpha_excess_max_deg: float = param(units="deg", ge=0, doc="outside bounds.toml's alpha band")
    beta_excess_max_deg: float = param(units="deg", ge=0, doc="outside bounds.toml's |beta| band")
    bands_judged: bool = param(
        False,
        doc="judge the alpha/beta excess (the paper's and held presets: their QPs hold the bands;"
        " the default constrains the safety set instead)",
    )
    quad_separation_min_m: float = param(
        0.6, units="m", ge=0, doc="closest the two quads' centres may come (ground.safety)"
    )
    cable_clearance_min_m: float = param(
        0.3, units="m", ge=0, doc="closest a quad may come to the other quad's cable"
    )
    cable_tension_min_n: float = param(
        0.2, units="N", ge=0, doc="both cables at least this taut throughout"
    )
    tilt_max_deg: float = param(45.0, units="deg", gt=0, le=90, doc="largest quad tilt")
    payload_below_min_m: float = param(
        0.3, units="m", doc="the payload at least this far below the lower quad"
    )


def load_limits(config_dir: str | Path | None = None, preset: str | None = None) -> TrackingLimits:
    """Load ``limits.toml`` from ``config_dir`` (default: the project config directory) with
    its ``[presets.<preset>]`` applied (the preset the stack flies; ConfigError if unknown)."""
    return load_file(config_dir, "limits.toml", TrackingLimits, preset=preset)


#: what a broken limit is, as the summary's ``broke`` names it
BROKE_KINDS = ("separation", "clearance", "tension", "payload_below", "tilt", "tracking",
               "x_bound", "band")  # fmt: skip


class Breach(NamedTuple):
    """The first limit a flight broke: ``kind`` of :data:`BROKE_KINDS` and the ``limit`` text
    "<metric> <value> <op> <limit>"."""

    kind: str
    limit: str


def verdict(summary: FlightSummary, limits: TrackingLimits) -> Breach | None:
    """The first limit the summary breaks, or None.

    Reads its ``safety`` (ground.safety: what collides or fails, judged first), its
    tracking's ``rmse_clipped_last10_m``, ``sim_s`` (the flight's length) and
    ``max_violation`` (alpha and beta only when ``limits.bands_judged``); for a flight of at
    least ``rmse_min_flight_s`` a missing or non-finite RMSE breaks the RMSE limit.
    """
    safety = summary.safety
    lower_bounds = (  # (kind, the metric's name in the text, its value, limit, unit)
        ("separation", "min_quad_separation_m", safety.min_quad_separation_m,
         limits.quad_separation_min_m, "m"),
        ("clearance", "min_cable_clearance_m", safety.min_cable_clearance_m,
         limits.cable_clearance_min_m, "m"),
        ("tension", "min_cable_tension_n", safety.min_cable_tension_n,
         limits.cable_tension_min_n, "N"),
        ("payload_below", "min_payload_below_m", safety.min_payload_below_m,
         limits.payload_below_min_m, "m"),
    )  # fmt: skip
    for kind, key, value, limit, unit in lower_bounds:
        if value is not None and value < limit:
            return Breach(kind, f"safety.{key} {value:.4g} {unit} < {limit:g} {unit}")
    tilt = safety.max_tilt_deg
    if tilt is not None and tilt > limits.tilt_max_deg:
        return Breach("tilt", f"safety.max_tilt_deg {tilt:.4g} deg > {limits.tilt_max_deg:g} deg")
    rmse = summary.tracking.rmse_clipped_last10_m
    judged = summary.sim_s >= limits.rmse_min_flight_s
    bad = rmse is None or not math.isfinite(rmse) or rmse > limits.rmse_clipped_last10_max_m
    if judged and bad:
        shown = "none" if rmse is None else f"{rmse:.4g} m"
        return Breach(
            "tracking", f"rmse_clipped_last10_m {shown} > {limits.rmse_clipped_last10_max_m:g} m"
        )
    v = summary.tracking.max_violation
    checks = [("x_bound", "x_m", v.x_m, limits.payload_x_excess_max_m, "m")]
    if limits.bands_judged:
        checks += [
            ("band", "alpha_deg", v.alpha_deg, limits.alpha_excess_max_deg, "deg"),
            ("band", "beta_deg", v.beta_deg, limits.beta_excess_max_deg, "deg"),
        ]
    for kind, key, value, limit, unit in checks:
        if value is not None and value > limit:
            return Breach(kind, f"max_violation.{key} {value:.4g} {unit} > {limit:g} {unit}")
    return None
