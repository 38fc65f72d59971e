"""TANDEM_SIM_STATE as numpy arrays, with the geometry every consumer derives from it.

World frame z up. Cable angles per the paper's eq. (1): rho = (quad - payload) / |...| =
[-sin b, -cos a cos b, sin a cos b], so b = asin(-rho_x), a = atan2(rho_z, -rho_y).
Euler angles ZYX (body->world R = Rz(psi) Ry(theta) Rx(phi)) from scalar-first quaternions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SimStateArrays:
    time_s: float
    tick: int
    quad_pos: np.ndarray  # (2, 3) m
    quad_vel: np.ndarray  # (2, 3) m/s
    quad_q: np.ndarray  # (2, 4) w, x, y, z body->world
    quad_rates: np.ndarray  # (2, 3) rad/s body FLU
    payload_pos: np.ndarray  # (3,) m
    payload_vel: np.ndarray  # (3,) m/s
    cable_tension: np.ndarray  # (2,) N
    cable_taut: np.ndarray  # (2,) bool
    rotor_speed: np.ndarray  # (8,) rad/s
    sim_status: int


def sim_state_arrays(msg) -> SimStateArrays:
    """Arrays of one decoded TANDEM_SIM_STATE message."""
    return SimStateArrays(
        time_s=msg.time_usec * 1e-6,
        tick=msg.tick,
        quad_pos=np.asarray(msg.quad_pos, float).reshape(2, 3),
        quad_vel=np.asarray(msg.quad_vel, float).reshape(2, 3),
        quad_q=np.asarray(msg.quad_q, float).reshape(2, 4),
        quad_rates=np.asarray(msg.quad_rates, float).reshape(2, 3),
        payload_pos=np.asarray(msg.payload_pos, float),
        payload_vel=np.asarray(msg.payload_vel, float),
        cable_tension=np.asarray(msg.cable_tension, float),
        cable_taut=np.array([bool(msg.cable_taut & 1), bool(msg.cable_taut & 2)]),
        rotor_speed=np.asarray(msg.rotor_speed, float),
        sim_status=msg.sim_status,
    )


def cable_angles(quad_pos, payload_pos) -> tuple[np.ndarray, np.ndarray]:
    """(alpha (..., 2), beta (..., 2)) rad from quad positions (..., 2, 3) and payload (..., 3)."""
    d = np.asarray(quad_pos, float) - np.asarray(payload_pos, float)[..., None, :]
    rho = d / np.linalg.norm(d, axis=-1, keepdims=True)
    beta = np.arcsin(np.clip(-rho[..., 0], -1.0, 1.0))
    alpha = np.arctan2(rho[..., 2], -rho[..., 1])
    return alpha, beta


def euler_zyx(q_wxyz) -> np.ndarray:
    """(phi, theta, psi) (..., 3) rad of scalar-first quaternions (..., 4), normalized here
    (float32 on the wire is unit only to ~1e-7)."""
    q = np.asarray(q_wxyz, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)
