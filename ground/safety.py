"""The safety set of a flight: what actually collides or fails, from the simulator's states.

The paper's alpha/beta bands stand in for "avoid the possible collisions"; these are the
things they protect, measured on every TANDEM_SIM_STATE of the flight (the lockstep state at
the actuator rate, 100 Hz by default; real time at ``node.state_rate_hz``):

- ``min_quad_separation_m``: the distance between the two quads' centres;
- ``min_cable_clearance_m``: each quad's distance from the other quad's cable (the segment
  from the payload to that quad);
- ``min_cable_tension_n``: the smaller cable tension (0 while a cable is slack);
- ``max_tilt_deg``: the larger angle between a quad's body z axis and world z;
- ``min_payload_below_m``: how far the payload hangs below the lower quad (negative: above).

World frame z up, SI; quaternions scalar-first (w, x, y, z) as on the wire.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

SAFETY_KEYS = (
    "min_quad_separation_m",
    "min_cable_clearance_m",
    "min_cable_tension_n",
    "max_tilt_deg",
    "min_payload_below_m",
)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (K,) of points p (K, 3) from the segments a -> b (K, 3 each)."""
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    s = np.clip(np.sum((p - a) * ab, axis=1) / length2, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


class BodyColumns(Protocol):
    """K states' bodies, as :class:`messages.state.SimStateColumns` holds them."""

    @property
    def quad_pos(self) -> np.ndarray: ...  # (K, 2, 3) m
    @property
    def quad_q(self) -> np.ndarray: ...  # (K, 2, 4) w, x, y, z body->world
    @property
    def payload_pos(self) -> np.ndarray: ...  # (K, 3) m
    @property
    def cable_tension(self) -> np.ndarray: ...  # (K, 2) N


def safety_metrics(states: BodyColumns) -> dict[str, float | None]:
    """The safety set's extremes over K ``states`` (any order; non-finite states skipped);
    every value None without a finite state."""
    finite = (
        np.isfinite(states.quad_pos).all(axis=(1, 2))
        & np.isfinite(states.quad_q).all(axis=(1, 2))
        & np.isfinite(states.payload_pos).all(axis=1)
    )
    if not finite.any():
        return dict.fromkeys(SAFETY_KEYS)
    quads, q = states.quad_pos[finite], states.quad_q[finite]  # (K, 2, 3), (K, 2, 4) wxyz
    payload, tension = states.payload_pos[finite], states.cable_tension[finite]
    norm2 = np.sum(q * q, axis=2)
    body_z_up = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2) / norm2  # R[2, 2] of each quad
    tilt = np.degrees(np.arccos(np.clip(body_z_up, -1.0, 1.0)))
    clearance = np.minimum(
        _segment_distance(quads[:, 0], payload, quads[:, 1]),
        _segment_distance(quads[:, 1], payload, quads[:, 0]),
    )
    tension = np.where(np.isfinite(tension), tension, 0.0)
    return {
        "min_quad_separation_m": float(np.min(np.linalg.norm(quads[:, 0] - quads[:, 1], axis=1))),
        "min_cable_clearance_m": float(np.min(clearance)),
        "min_cable_tension_n": float(np.min(tension)),
        "max_tilt_deg": float(np.max(tilt)),
        "min_payload_below_m": float(np.min(np.min(quads[:, :, 2], axis=1) - payload[:, 2])),
    }
