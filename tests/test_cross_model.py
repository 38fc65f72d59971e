"""Cross-check: the simulator (Newton-Euler, quaternions, cable constraints) against the
flight package's Euler-Lagrange model in the paper's coordinates (DESIGN.md section 3).

Both start from the simulator's trim pose and get the same rotor commands, held over
0.2 s ticks, for 2 s of moderately aggressive motion with the cables taut. The
rigid-body -> paper-state conversion is written here from the definitions (paper eq. 1),
independently of either package.
"""

from __future__ import annotations

import numpy as np

from common.vehicle import load_vehicle
from flight.model import PaperModel
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()
TICK_S = 0.2


def euler_zyx(q):
    """ZYX (phi, theta, psi) of a wxyz quaternion, R = Rz(psi) Ry(theta) Rx(phi)."""
    w, x, y, z = q
    return np.array(
        [
            np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)),
            np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
        ]
    )


def rotation_from_quaternion(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_from_euler(phi, theta, psi):
    cf, sf, ct, st, cp, sp = (
        np.cos(phi),
        np.sin(phi),
        np.cos(theta),
        np.sin(theta),
        np.cos(psi),
        np.sin(psi),
    )
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    return rz @ ry @ rx


def paper_state_of(s) -> np.ndarray:
    """The paper's 26-state from a simulator PlantState (taut cables)."""
    x = np.zeros(26)
    x[0:6:2] = s.payload_position
    x[1:6:2] = s.payload_velocity
    for k in range(2):
        d = s.quad_position[k] - s.payload_position
        rho = d / np.linalg.norm(d)
        rho_dot = (s.quad_velocity[k] - s.payload_velocity) / np.linalg.norm(d)
        beta = np.arcsin(-rho[0])
        alpha = np.arctan2(rho[2], -rho[1])
        d_alpha = np.array([0, np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)])
        d_beta = np.array(
            [-np.cos(beta), np.cos(alpha) * np.sin(beta), -np.sin(alpha) * np.sin(beta)]
        )
        phi, theta, psi = euler_zyx(s.quad_quaternion[k])
        w = np.array(
            [
                [1, 0, -np.sin(theta)],
                [0, np.cos(phi), np.sin(phi) * np.cos(theta)],
                [0, -np.sin(phi), np.cos(phi) * np.cos(theta)],
            ]
        )
        eta_dot = np.linalg.solve(w, s.quad_body_rates[k])
        coords = [alpha, beta, phi, theta, psi]
        rates = [rho_dot @ d_alpha / np.cos(beta) ** 2, rho_dot @ d_beta, *eta_dot]
        base = 6 + 10 * k
        x[base : base + 10 : 2] = coords
        x[base + 1 : base + 10 : 2] = rates
    return x


def test_simulator_agrees_with_the_paper_model():
    plant = Plant(VEHICLE, load_sim_config())
    paper = PaperModel(VEHICLE)
    x = paper_state_of(plant.state())
    # Collective steps of up to +-40 rad/s with differential +-10 rad/s whose sign pattern
    # swings the attitudes back and forth (open loop, nothing else keeps them bounded).
    rng = np.random.default_rng(42)
    sign = np.array([1, -1, -1, 1, 1, -1, -1, 1, 1, -1.0])
    differential = sign[:, None] * rng.uniform(-10.0, 10.0, size=8)
    commands = plant.trim_rotor_speeds + rng.uniform(-40.0, 40.0, size=(10, 1)) + differential
    euler_trim = np.concatenate([x[10:16:2], x[20:26:2]])
    swing = 0.0
    worst_pos = worst_att = 0.0
    for u in commands:
        plant.set_rotor_speeds(u)
        assert plant.advance(TICK_S) is None
        x = paper.simulate(x, u, TICK_S, plant.step_s)
        s = plant.state()
        assert s.cable_taut.all() and (s.cable_tension > 0.1).all()
        worst_pos = max(worst_pos, np.abs(s.payload_position - x[0:6:2]).max())
        for k in range(2):
            base = 6 + 10 * k
            euler = x[base + 4 : base + 10 : 2]
            swing = max(swing, np.abs(euler - euler_trim[3 * k : 3 * k + 3]).max())
            worst_att = max(worst_att, np.abs(euler_zyx(s.quad_quaternion[k]) - euler).max())
            rel = rotation_from_quaternion(s.quad_quaternion[k]).T @ rotation_from_euler(*euler)
            axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
            worst_att = max(worst_att, np.arcsin(min(1.0, np.linalg.norm(axis) / 2)))
            quad_model = x[0:6:2] + VEHICLE.cable_length * np.array(
                [
                    -np.sin(x[base + 2]),
                    -np.cos(x[base]) * np.cos(x[base + 2]),
                    np.sin(x[base]) * np.cos(x[base + 2]),
                ]
            )
            worst_pos = max(worst_pos, np.abs(s.quad_position[k] - quad_model).max())
    moved = np.abs(s.payload_position - plant.trim.payload_position).max()
    print(
        f"payload moved {moved:.3f} m, Euler angles swung {np.degrees(swing):.1f} deg; "
        f"worst position gap {worst_pos:.2e} m, attitude gap {worst_att:.2e} rad"
    )
    assert moved > 0.2 and np.degrees(swing) > 5.0  # the sequence really moved the system
    assert worst_pos <= 1e-6
    assert worst_att <= 1e-6
