"""The initial trim pose from the simulator's own static force balance (not flight's trim).

With the payload at rest the cable tensions T_k satisfy T_1 rho_1 + T_2 rho_2 = m_P g e3;
each quad then needs the thrust vector F_k = m_Q g e3 + T_k rho_k, i.e. body z along F_k
(zero yaw, ZYX angles phi = asin(-F_y/|F|), theta = atan2(F_x, F_z)) and four equal
rotor speeds w = sqrt(|F_k| / (4 kF)); equal speeds also cancel the in-plane forces and
the yaw moment of eq. (4). For the default pose tan(theta) = (m_P/2) / (m_Q + m_P/2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.config import cable_directions


@dataclass(frozen=True)
class TrimPose:
    """Bodies at rest in static balance; world frame z up, SI."""

    payload_pos: np.ndarray  # (3,) m
    quad_pos: np.ndarray  # (2,3) m
    quad_q: np.ndarray  # (2,4) wxyz body->world
    euler_rad: np.ndarray  # (2,3) ZYX roll, pitch, yaw of each quad
    rotor_speed: np.ndarray  # (8,) rad/s
    cable_tension: np.ndarray  # (2,) N


def trim_pose(plant, initial) -> TrimPose:
    """Trim for sim.config.PlantParameters ``plant`` and the ``initial`` config table."""
    g = plant.gravity
    rho = cable_directions(initial.alpha_deg, initial.beta_deg)
    tension = np.linalg.lstsq(rho.T, np.array([0.0, 0.0, plant.payload_mass * g]), rcond=None)[0]
    payload = np.asarray(initial.payload_position_m, dtype=float)
    quad_pos = payload + plant.cable_length * rho
    quaternion = np.zeros((2, 4))
    euler = np.zeros((2, 3))
    rotor = np.zeros(8)
    for k in range(2):
        force = np.array([0.0, 0.0, plant.quad_mass[k] * g]) + tension[k] * rho[k]
        thrust = float(np.linalg.norm(force))
        phi = float(np.arcsin(-force[1] / thrust))
        theta = float(np.arctan2(force[0], force[2]))
        euler[k] = (phi, theta, 0.0)
        cp, sp, ct, st = np.cos(phi / 2), np.sin(phi / 2), np.cos(theta / 2), np.sin(theta / 2)
        quaternion[k] = (ct * cp, ct * sp, st * cp, -st * sp)  # Ry(theta) Rx(phi)
        speed = float(np.sqrt(thrust / (4.0 * plant.thrust_coefficient)))
        if not plant.rotor_speed_min <= speed <= plant.rotor_speed_max:
            raise ValueError(
                f"trim of quad {k + 1} needs rotor speed {speed:.1f} rad/s, outside "
                f"[{plant.rotor_speed_min}, {plant.rotor_speed_max}]"
            )
        rotor[4 * k : 4 * k + 4] = speed
    return TrimPose(payload, quad_pos, quaternion, euler, rotor, tension)
