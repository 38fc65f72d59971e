"""Flight metrics from per-tick samples: the summary printed by ``fly --json`` and ``report``.

A flight's samples are one row per controller tick from the mission start: the simulator's
state of that tick and the controller status answering it (same ``time_usec``). The same
function serves live flights (samples from the bus) and recordings (samples read back).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from common.bounds import StateBounds
from messages.state import cable_angles


@dataclass
class FlightSamples:
    """Per-tick rows, world frame z up, SI; ``t_s`` is seconds since the mission start."""

    t_s: list = field(default_factory=list)
    payload_pos: list = field(default_factory=list)  # (3,) m
    ref_pos: list = field(default_factory=list)  # (3,) m, the reference the tick flew
    quad_pos: list = field(default_factory=list)  # (2, 3) m
    rotor_speed: list = field(default_factory=list)  # (8,) rad/s
    solve_time_s: list = field(default_factory=list)  # MPC solve time, NaN when not run
    latency_s: list = field(default_factory=list)  # state receipt -> command publish, wall
    missed_deadlines: int = 0

    def add(
        self, t_s, payload_pos, ref_pos, quad_pos, rotor_speed, solve_time_s, latency_s, missed
    ):
        self.t_s.append(float(t_s))
        self.payload_pos.append(np.asarray(payload_pos, float))
        self.ref_pos.append(np.asarray(ref_pos, float))
        self.quad_pos.append(np.asarray(quad_pos, float).reshape(2, 3))
        self.rotor_speed.append(np.asarray(rotor_speed, float))
        self.solve_time_s.append(float(solve_time_s))
        self.latency_s.append(float(latency_s))
        self.missed_deadlines = int(missed)

    def __len__(self) -> int:
        return len(self.t_s)


def _rmse(err: np.ndarray) -> float | None:
    if err.size == 0:
        return None
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def _band_violation(values: np.ndarray, lo: float, hi: float) -> float:
    if values.size == 0:
        return 0.0
    return float(max(0.0, np.max(lo - values), np.max(values - hi)))


def summarize(samples: FlightSamples, bounds: StateBounds, duration_s: float) -> dict:
    """Metrics of one flight (keys of ``fly --json`` that come from the samples)."""
    n = len(samples)
    t = np.asarray(samples.t_s, float)
    pos = np.asarray(samples.payload_pos, float).reshape(n, 3)
    ref = np.asarray(samples.ref_pos, float).reshape(n, 3)
    quads = np.asarray(samples.quad_pos, float).reshape(n, 2, 3)
    rotors = np.asarray(samples.rotor_speed, float).reshape(n, 8)
    ref_clipped = ref.copy()
    ref_clipped[:, 0] = np.maximum(ref_clipped[:, 0], bounds.payload_x_min_m)
    last10 = t >= duration_s - 10.0
    alpha, beta = cable_angles(quads, pos) if n else (np.zeros((0, 2)), np.zeros((0, 2)))
    alpha_deg, beta_deg = np.degrees(alpha), np.degrees(beta)
    beta_violation = max(
        _band_violation(beta_deg[:, 0], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
        _band_violation(-beta_deg[:, 1], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
    )
    solve = np.asarray(samples.solve_time_s, float)
    solve = solve[np.isfinite(solve) & (solve > 0)] * 1e3
    steps = np.abs(np.diff(rotors, axis=0)) if n > 1 else np.zeros((0, 8))

    latency = np.asarray(samples.latency_s, float) * 1e3

    def pct(q, values=solve):
        return float(np.percentile(values, q)) if values.size else None

    return {
        "rmse_m": _rmse(pos - ref),
        "rmse_clipped_m": _rmse(pos - ref_clipped),
        "rmse_clipped_last10_m": _rmse((pos - ref_clipped)[last10]),
        "max_violation": {
            "x_m": float(max(0.0, np.max(bounds.payload_x_min_m - pos[:, 0]))) if n else 0.0,
            "alpha_deg": _band_violation(alpha_deg, bounds.alpha_min_deg, bounds.alpha_max_deg),
            "beta_deg": beta_violation,
        },
        "rotor_min_rad_s": float(rotors.min()) if n else None,
        "rotor_max_rad_s": float(rotors.max()) if n else None,
        "rotor_step_max_rad_s": float(steps.max()) if steps.size else 0.0,
        "solve_ms": {
            "p50": pct(50),
            "p99": pct(99),
            "max": float(solve.max()) if solve.size else None,
        },
        "latency_ms": {"p50": pct(50, latency), "p99": pct(99, latency)},
        "missed_deadlines": samples.missed_deadlines,
        "ticks": n,
        "sim_s": float(t[-1]) if n else 0.0,
    }


def clean_summary(summary: dict) -> dict:
    """JSON-safe copy of a summary (numpy numbers as floats, NaN and inf as None), as
    ``fly --json`` prints it."""
    clean = json.loads(json.dumps(summary, default=float), parse_constant=lambda c: None)
    return {
        k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in clean.items()
    }
