"""Cross-check: the simulator (Newton-Euler, quaternions, cable constraints) against the
flight package's Euler-Lagrange model in the paper's coordinates (docs/architecture.md, Two models).

Both start from the simulator's trim pose and get the same rotor commands, held over
0.2 s ticks, for 2 s of moderately aggressive motion with the cables taut. The
rigid-body -> paper-state conversion is written here from the definitions (paper eq. 1),
independently of either package.
"""

from __future__ import annotations

import dataclasses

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
    x[0:6:2] = s.payload_pos
    x[1:6:2] = s.payload_vel
    for k in range(2):
        d = s.quad_pos[k] - s.payload_pos
        rho = d / np.linalg.norm(d)
        rho_dot = (s.quad_vel[k] - s.payload_vel) / np.linalg.norm(d)
        beta = np.arcsin(-rho[0])
        alpha = np.arctan2(rho[2], -rho[1])
        d_alpha = np.array([0, np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)])
        d_beta = np.array(
            [-np.cos(beta), np.cos(alpha) * np.sin(beta), -np.sin(alpha) * np.sin(beta)]
        )
        phi, theta, psi = euler_zyx(s.quad_q[k])
        w = np.array(
            [
                [1, 0, -np.sin(theta)],
                [0, np.cos(phi), np.sin(phi) * np.cos(theta)],
                [0, -np.sin(phi), np.cos(phi) * np.cos(theta)],
            ]
        )
        eta_dot = np.linalg.solve(w, s.quad_rates[k])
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
        worst_pos = max(worst_pos, np.abs(s.payload_pos - x[0:6:2]).max())
        for k in range(2):
            base = 6 + 10 * k
            euler = x[base + 4 : base + 10 : 2]
            swing = max(swing, np.abs(euler - euler_trim[3 * k : 3 * k + 3]).max())
            worst_att = max(worst_att, np.abs(euler_zyx(s.quad_q[k]) - euler).max())
            rel = rotation_from_quaternion(s.quad_q[k]).T @ rotation_from_euler(*euler)
            axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
            worst_att = max(worst_att, np.arcsin(min(1.0, np.linalg.norm(axis) / 2)))
            quad_model = x[0:6:2] + VEHICLE.cable_length * np.array(
                [
                    -np.sin(x[base + 2]),
                    -np.cos(x[base]) * np.cos(x[base + 2]),
                    np.sin(x[base]) * np.cos(x[base + 2]),
                ]
            )
            worst_pos = max(worst_pos, np.abs(s.quad_pos[k] - quad_model).max())
    moved = np.abs(s.payload_pos - plant.trim.payload_pos).max()
    print(
        f"payload moved {moved:.3f} m, Euler angles swung {np.degrees(swing):.1f} deg; "
        f"worst position gap {worst_pos:.2e} m, attitude gap {worst_att:.2e} rad"
    )
    assert moved > 0.2 and np.degrees(swing) > 5.0  # the sequence really moved the system
    assert worst_pos <= 1e-6
    assert worst_att <= 1e-6


# --------------------------------------------------------------------------------------
# Asymmetric plants and a slack-and-re-taut episode. The flight package's model has one
# quad mass, so unequal quads are checked against a second, independent Euler-Lagrange
# model written here from the kinetic energy (mass matrix by its Jacobians, velocity
# terms by complex-step derivatives of the mass matrix), which is itself first checked
# against flight.model on a symmetric plant.


def _cable_unit(a, b):
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    rho = np.array([-sb, -ca * cb, sa * cb])
    return rho, np.array([0 * a, sa * cb, ca * cb]), np.array([-cb, ca * sb, -sa * sb])


def _w_matrix(phi, theta):
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    z = 0 * phi
    return np.array([[1 + z, z, -st], [z, cf, sf * ct], [z, -sf, cf * ct]])


class LagrangeModel:
    """The paper's coordinates q (13) with per-quad masses ``quad_mass`` (2,), one inertia
    (3,) for both quads; rotor forces and torques as documented in sim.dynamics."""

    def __init__(self, quad_mass, payload_mass, inertia, cable_length, kf, km, arm, g):
        self.mq, self.mp = np.asarray(quad_mass, float), payload_mass
        self.inertia = np.diag(inertia)
        self.length, self.kf, self.km, self.arm, self.g = cable_length, kf, km, arm, g

    def _jacobians(self, q):
        """Per quad: the (3, 13) Jacobian of its position and the (3, 13) map q' -> Omega."""
        out = []
        for k in range(2):
            o = 3 + 5 * k
            _, r_a, r_b = _cable_unit(q[o], q[o + 1])
            jp = np.zeros((3, 13), dtype=q.dtype)
            jp[:, 0:3] = np.eye(3)
            jp[:, o], jp[:, o + 1] = self.length * r_a, self.length * r_b
            jw = np.zeros((3, 13), dtype=q.dtype)
            jw[:, o + 2 : o + 5] = _w_matrix(q[o + 2], q[o + 3])
            out.append((jp, jw))
        return out

    def mass_matrix(self, q):
        m = np.zeros((13, 13), dtype=q.dtype)
        m[0:3, 0:3] += self.mp * np.eye(3)
        for k, (jp, jw) in enumerate(self._jacobians(q)):
            m += self.mq[k] * jp.T @ jp + jw.T @ self.inertia @ jw
        return m

    def accelerations(self, q, qd, u):
        m = self.mass_matrix(q)
        dm = np.zeros((13, 13, 13))  # dM/dq_i by complex step (M does not depend on xP)
        for i in range(3, 13):
            qc = q.astype(complex)
            qc[i] += 1e-30j
            dm[i] = self.mass_matrix(qc).imag / 1e-30
        coriolis = np.einsum("i,ijk,k->j", qd, dm, qd) - 0.5 * np.einsum("j,ijk,k->i", qd, dm, qd)
        force = np.zeros(13)
        force[2] -= self.mp * self.g
        for k, (jp, jw) in enumerate(self._jacobians(q)):
            o = 3 + 5 * k
            s = np.asarray(u[4 * k : 4 * k + 4], float) ** 2
            body_force = np.array(
                [self.km * (s[1] - s[3]), self.km * (s[0] - s[2]), self.kf * s.sum()]
            )
            torque = np.array(
                [self.arm * self.kf * (s[1] - s[3]), self.arm * self.kf * (s[2] - s[0]),
                 self.arm * self.km * (s[0] - s[1] + s[2] - s[3])]
            )  # fmt: skip
            rot = rotation_from_euler(q[o + 2], q[o + 3], q[o + 4])
            force += jp.T @ (rot @ body_force - [0.0, 0.0, self.mq[k] * self.g])
            force += jw.T @ torque
        return np.linalg.solve(m, force - coriolis)

    def simulate(self, x, u, duration_s, h):
        """RK4 with u held; x in the paper's 26-state order."""

        def f(x):
            q, qd = x[0::2], x[1::2]
            out = np.empty(26)
            out[0::2], out[1::2] = qd, self.accelerations(q, qd, u)
            return out

        for _ in range(round(duration_s / h)):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x


def _lagrange_model(params) -> LagrangeModel:
    return LagrangeModel(
        params.quad_mass, params.payload_mass, params.inertia, params.cable_length,
        params.thrust_coefficient, params.horizontal_coefficient, params.arm_length,
        params.gravity,
    )  # fmt: skip


def _plant_with(**factors) -> Plant:
    cfg = load_sim_config()
    return Plant(VEHICLE, dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, **factors)))


def _fly_both(plant, model, x, commands, tick_s, h):
    """Worst payload and quad position gap (m) over ``commands`` held ``tick_s`` each."""
    worst = 0.0
    for u in commands:
        plant.set_rotor_speeds(u)
        assert plant.advance(tick_s) is None
        x = model.simulate(x, u, tick_s, h)
        s = plant.state()
        assert s.cable_taut.all()
        worst = max(worst, np.abs(s.payload_pos - x[0:6:2]).max())
        for k in range(2):
            base = 6 + 10 * k
            rho = np.array(
                [-np.sin(x[base + 2]), -np.cos(x[base]) * np.cos(x[base + 2]),
                 np.sin(x[base]) * np.cos(x[base + 2])]
            )  # fmt: skip
            quad = x[0:6:2] + plant.params.cable_length * rho
            worst = max(worst, np.abs(s.quad_pos[k] - quad).max())
    return worst, x


def _swinging_commands(plant, n, seed):
    rng = np.random.default_rng(seed)
    sign = np.array([1, -1, -1, 1, 1, -1, -1, 1, 1, -1.0])[:n]
    return (
        plant.trim_rotor_speeds
        + rng.uniform(-30.0, 30.0, size=(n, 1))
        + sign[:, None] * rng.uniform(-8.0, 8.0, size=8)
    )


def test_the_second_model_agrees_with_the_paper_model():
    params = _plant_with().params
    lagrange, paper = _lagrange_model(params), PaperModel(VEHICLE)
    x = paper_state_of(_plant_with().state())
    u = _swinging_commands(_plant_with(), 1, 5)[0]
    a = lagrange.simulate(x, u, 0.2, 2e-3)
    b = paper.simulate(x, u, 0.2, 2e-3)
    assert np.abs(a - x).max() > 1e-3  # it moved
    assert np.abs(a - b).max() <= 1e-10


def test_simulator_agrees_with_the_second_model_on_an_asymmetric_plant():
    """Unequal quads (x0.9, x1.15), Ixx != Iyy != Izz, heavier payload, shorter cables."""
    plant = _plant_with(
        quad_mass=(0.9, 1.15), quad_inertia=(0.8, 1.25, 1.1), payload_mass=1.2, cable_length=0.9,
        thrust_coefficient=1.05, moment_coefficient=0.9,
    )  # fmt: skip
    assert plant.params.inertia[0] != plant.params.inertia[1]
    s = plant.state()
    assert np.abs(s.quad_pos[0] - s.payload_pos).max() > 0  # trim of this plant
    model = _lagrange_model(plant.params)
    x = paper_state_of(s)
    # The asymmetric trim holds in the second model too (independent static balance).
    assert np.abs(model.accelerations(x[0::2], x[1::2], plant.trim_rotor_speeds)).max() < 1e-9
    worst, x_end = _fly_both(plant, model, x, _swinging_commands(plant, 3, 7), TICK_S, 2e-3)
    moved = np.abs(x_end[0:6:2] - x[0:6:2]).max()
    print(f"asymmetric plant: payload moved {moved:.3f} m, worst gap {worst:.2e} m")
    assert moved > 0.05
    assert worst <= 1e-6


def test_slack_and_retaut_episode_then_the_models_agree_again():
    """The quads dive at 0.5 m/s from trim: both cables go slack (the payload falls freely:
    closed form), snap taut with a plastic impact, and from the state after the impact
    the simulator and the second model agree again (unequal quads)."""
    plant = _plant_with(quad_mass=(0.95, 1.1))
    s0 = plant.state()
    dive = np.array([0.0, 0.0, -0.5])
    plant.set_state(dataclasses.replace(s0, quad_vel=np.array([dive, dive])))
    g = plant.params.gravity
    slack_seen, retaut_at = False, None
    for i in range(1, 400):
        assert plant.advance(plant.step_s) is None
        s = plant.state()
        if not s.cable_taut.any():
            slack_seen = True
            t = i * plant.step_s
            free_fall = s0.payload_pos + np.array([0.0, 0.0, -0.5 * g * t * t])
            assert np.abs(s.payload_pos - free_fall).max() <= 1e-9
        if slack_seen and s.cable_taut.all():
            retaut_at = s.time_s
            break
    assert slack_seen and retaut_at is not None
    # After the impact nothing separates along a cable: the paper's coordinates hold again.
    for k in range(2):
        d = s.quad_pos[k] - s.payload_pos
        assert abs(np.linalg.norm(d) - plant.params.cable_length) <= 1e-9
        assert abs(d @ (s.quad_vel[k] - s.payload_vel)) <= 1e-9
    model = _lagrange_model(plant.params)
    commands = np.tile(plant.trim_rotor_speeds, (2, 1)) + 15.0
    worst, _ = _fly_both(plant, model, paper_state_of(s), commands, TICK_S, 2e-3)
    print(f"re-taut at {retaut_at:.3f} s, worst gap afterwards {worst:.2e} m")
    assert worst <= 1e-6
