"""Rigid-body truth <-> paper state, against scipy rotations and the model's own kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.vehicle import load_vehicle
from flight.estimator import paper_state, rigid_body_state
from flight.model import N_Q, Q_INDEX, PaperModel, join_state

VEHICLE = load_vehicle()
MODEL = PaperModel(VEHICLE)


def random_state(rng) -> np.ndarray:
    q = np.zeros(N_Q)
    q[0:3] = rng.uniform(-3, 3, 3)
    for k, beta0 in ((1, 0.8), (2, -0.8)):
        q[Q_INDEX[f"alpha{k}"]] = np.pi / 2 + rng.uniform(-0.4, 0.4)
        q[Q_INDEX[f"beta{k}"]] = beta0 + rng.uniform(-0.3, 0.3)
        q[Q_INDEX[f"phi{k}"]] = rng.uniform(-1.0, 1.0)
        q[Q_INDEX[f"theta{k}"]] = rng.uniform(-1.0, 1.0)
        q[Q_INDEX[f"psi{k}"]] = rng.uniform(-3.0, 3.0)
    return join_state(q, rng.normal(0, 1.0, N_Q))


def euler_idx(k):
    return [Q_INDEX[f"phi{k}"], Q_INDEX[f"theta{k}"], Q_INDEX[f"psi{k}"]]


@pytest.mark.parametrize("seed", range(4))
def test_rigid_body_state_against_independent_kinematics(seed):
    rng = np.random.default_rng(seed)
    x = random_state(rng)
    q, qd = x[0::2], x[1::2]
    pos, vel, quat, rates, p, v = rigid_body_state(x, VEHICLE.cable_length)
    np.testing.assert_allclose(pos, MODEL.quad_positions(x), atol=1e-14)
    # quad velocity = d/dt of the model's quad positions (central difference along qd)
    h = 1e-6
    step = join_state(qd * h, np.zeros(N_Q))
    fd = (MODEL.quad_positions(x + step) - MODEL.quad_positions(x - step)) / (2 * h)
    np.testing.assert_allclose(vel, fd, atol=1e-8)
    for k in (1, 2):
        eta = q[euler_idx(k)]
        rot = Rotation.from_euler("ZYX", eta[::-1])  # intrinsic Z-Y-X = Rz Ry Rx
        xyzw = rot.as_quat()  # scipy is scalar-last
        wxyz = np.r_[xyzw[3], xyzw[:3]]
        assert min(np.abs(quat[k - 1] - wxyz).max(), np.abs(quat[k - 1] + wxyz).max()) < 1e-14
        # body rates: Omega^x = R^T dR/dt, dR/dt by central difference along eta_dot
        eta_dot = qd[euler_idx(k)]
        r_plus = Rotation.from_euler("ZYX", (eta + h * eta_dot)[::-1]).as_matrix()
        r_minus = Rotation.from_euler("ZYX", (eta - h * eta_dot)[::-1]).as_matrix()
        S = rot.as_matrix().T @ (r_plus - r_minus) / (2 * h)
        np.testing.assert_allclose(rates[k - 1], [S[2, 1], S[0, 2], S[1, 0]], atol=1e-8)
    np.testing.assert_array_equal(p, q[0:3])
    np.testing.assert_array_equal(v, qd[0:3])


@pytest.mark.parametrize("seed", range(4))
def test_paper_state_inverts_rigid_body_state(seed):
    x = random_state(np.random.default_rng(100 + seed))
    np.testing.assert_allclose(
        paper_state(*rigid_body_state(x, VEHICLE.cable_length)), x, atol=1e-12
    )


def test_default_cable_length_is_the_configured_one():
    x = random_state(np.random.default_rng(5))
    for a, b in zip(rigid_body_state(x), rigid_body_state(x, VEHICLE.cable_length), strict=True):
        np.testing.assert_array_equal(a, b)


def test_paper_state_is_insensitive_to_quaternion_sign_and_norm_and_cable_stretch():
    x = random_state(np.random.default_rng(6))
    pos, vel, quat, rates, p, v = rigid_body_state(x, VEHICLE.cable_length)
    stretch = 1.002
    pos_s = p + (pos - p) * stretch
    vel_s = v + (vel - v) * stretch  # angular rates unchanged, lengths 0.2 % long
    y = paper_state(pos_s, vel_s, -1.3 * quat, rates, p, v)
    np.testing.assert_allclose(y, x, atol=1e-12)


def test_paper_state_from_simulator_style_inputs_at_trim():
    """Level-ish quads at the operating point: alpha 90 deg, beta +-45 deg, theta from the quaternion."""
    r = VEHICLE.cable_length / np.sqrt(2)
    pos = np.array([[-r, 0, r], [r, 0, r]])
    theta = np.radians(8.7462)
    quat = np.array(
        [
            [np.cos(-theta / 2), 0, np.sin(-theta / 2), 0],
            [np.cos(theta / 2), 0, np.sin(theta / 2), 0],
        ]
    )
    x = paper_state(pos, np.zeros((2, 3)), quat, np.zeros((2, 3)), np.zeros(3), np.zeros(3))
    q = x[0::2]
    np.testing.assert_allclose(q[[Q_INDEX["alpha1"], Q_INDEX["alpha2"]]], np.pi / 2, atol=1e-15)
    np.testing.assert_allclose(
        q[[Q_INDEX["beta1"], Q_INDEX["beta2"]]], [np.pi / 4, -np.pi / 4], atol=1e-15
    )
    np.testing.assert_allclose(
        q[[Q_INDEX["theta1"], Q_INDEX["theta2"]]], [-theta, theta], atol=1e-15
    )
    np.testing.assert_array_equal(x[1::2], 0.0)
