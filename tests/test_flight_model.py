"""The paper's EL model against independent truths: virtual work, kinetic energy, EL, energy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.vehicle import load_vehicle
from flight.model import (
    N_Q,
    Q_INDEX,
    STATE_NAMES,
    X_INDEX,
    PaperModel,
    join_state,
    split_state,
)

VEHICLE = load_vehicle()
MODEL = PaperModel(VEHICLE)
H_CS = 1e-30  # complex step


def random_q(rng) -> np.ndarray:
    """A generic configuration away from the cable and Euler singularities."""
    q = np.zeros(N_Q)
    q[0:3] = rng.uniform(-2, 2, 3)
    for k, beta0 in ((1, 0.8), (2, -0.8)):
        q[Q_INDEX[f"alpha{k}"]] = np.pi / 2 + rng.uniform(-0.5, 0.5)
        q[Q_INDEX[f"beta{k}"]] = beta0 + rng.uniform(-0.4, 0.4)
        q[Q_INDEX[f"phi{k}"]] = rng.uniform(-0.6, 0.6)
        q[Q_INDEX[f"theta{k}"]] = rng.uniform(-0.6, 0.6)
        q[Q_INDEX[f"psi{k}"]] = rng.uniform(-3, 3)
    return q


def cable_dir(alpha, beta):
    return np.array([-np.sin(beta), -np.cos(alpha) * np.cos(beta), np.sin(alpha) * np.cos(beta)])


def quad_pos(q, k):
    """xi_Qk (3,), complex-safe."""
    return q[0:3] + VEHICLE.cable_length * cable_dir(
        q[Q_INDEX[f"alpha{k}"]], q[Q_INDEX[f"beta{k}"]]
    )


def euler(q, k):
    return q[[Q_INDEX[f"phi{k}"], Q_INDEX[f"theta{k}"], Q_INDEX[f"psi{k}"]]]


def rot_zyx(eta):
    """Rz(psi) Ry(theta) Rx(phi) as an explicit product, complex-safe."""
    f, t, s = eta
    one, zero = np.ones_like(f), np.zeros_like(f)
    rx = np.array([[one, zero, zero], [zero, np.cos(f), -np.sin(f)], [zero, np.sin(f), np.cos(f)]])
    ry = np.array([[np.cos(t), zero, np.sin(t)], [zero, one, zero], [-np.sin(t), zero, np.cos(t)]])
    rz = np.array([[np.cos(s), -np.sin(s), zero], [np.sin(s), np.cos(s), zero], [zero, zero, one]])
    return rz @ ry @ rx


def w_paper(eta):
    """W of the paper's eq. (1)."""
    f, t = eta[0], eta[1]
    return np.array(
        [
            [1, 0, -np.sin(t)],
            [0, np.cos(f), np.sin(f) * np.cos(t)],
            [0, -np.sin(f), np.cos(f) * np.cos(t)],
        ]
    )


def cs_jacobian(fun, z):
    """d fun / d z by complex step: exact to round-off."""
    cols = []
    for i in range(z.size):
        dz = z.astype(complex)
        dz[i] += 1j * H_CS
        cols.append(np.imag(fun(dz)) / H_CS)
    return np.stack(cols, axis=-1)


def reference_mass_matrix(q):
    """sum m J^T J over point masses + J_Omega^T I J_Omega, with J_Omega from R^T dR/d eta."""
    mp, mq = VEHICLE.payload_mass, VEHICLE.quad_mass
    inertia = np.diag([VEHICLE.inertia_xx, VEHICLE.inertia_yy, VEHICLE.inertia_zz])
    M = np.zeros((N_Q, N_Q))
    M[0:3, 0:3] += mp * np.eye(3)
    for k in (1, 2):
        J = cs_jacobian(lambda z, k=k: quad_pos(z, k), q)
        M += mq * J.T @ J
        idx = [Q_INDEX[f"phi{k}"], Q_INDEX[f"theta{k}"], Q_INDEX[f"psi{k}"]]
        R = rot_zyx(euler(q, k))
        dR = cs_jacobian(lambda e: rot_zyx(e), euler(q, k))  # (3, 3, 3): last axis = eta_i
        j_omega = np.zeros((3, N_Q))
        for i, col in enumerate(idx):
            S = R.T @ dR[:, :, i]
            j_omega[:, col] = [S[2, 1], S[0, 2], S[1, 0]]
        M += j_omega.T @ inertia @ j_omega
    return M


def reference_generalized_forces(q, u):
    """J^T F_total (J = d xi_Q / d q) + W^T tau_body, rotor forces of eq. (4)-(5)."""
    kf, km, lq = VEHICLE.thrust_coefficient, VEHICLE.horizontal_coefficient, VEHICLE.arm_length
    out = np.zeros(N_Q)
    for k in (1, 2):
        w2 = np.asarray(u[4 * (k - 1) : 4 * k]) ** 2
        e1, e2, e3 = np.eye(3)
        f_body = [
            kf * w2[0] * e3 + km * w2[0] * e2,
            kf * w2[1] * e3 + km * w2[1] * e1,
            kf * w2[2] * e3 - km * w2[2] * e2,
            kf * w2[3] * e3 - km * w2[3] * e1,
        ]
        arms = [lq * e1, lq * e2, -lq * e1, -lq * e2]
        eta = euler(q, k)
        R = Rotation.from_euler("ZYX", eta[::-1]).as_matrix()
        f_total = R @ np.sum(f_body, axis=0)
        tau_body = np.sum([np.cross(s, f) for s, f in zip(arms, f_body, strict=True)], axis=0)
        J = cs_jacobian(lambda z, k=k: quad_pos(z, k), q)
        out += J.T @ f_total
        idx = [Q_INDEX[f"phi{k}"], Q_INDEX[f"theta{k}"], Q_INDEX[f"psi{k}"]]
        out[idx] += w_paper(eta).T @ tau_body
    return out


def test_state_layout_is_paper_order():
    assert STATE_NAMES[:8] == (
        "x_p",
        "x_p_dot",
        "y_p",
        "y_p_dot",
        "z_p",
        "z_p_dot",
        "alpha1",
        "alpha1_dot",
    )
    assert X_INDEX["beta2"] == 18 and X_INDEX["psi2_dot"] == 25 and X_INDEX["theta1"] == 12
    rng = np.random.default_rng(1)
    q, qd = rng.normal(size=13), rng.normal(size=13)
    x = join_state(q, qd)
    assert (
        x[X_INDEX["phi2"]] == q[Q_INDEX["phi2"]] and x[X_INDEX["phi2_dot"]] == qd[Q_INDEX["phi2"]]
    )
    q2, qd2 = split_state(x)
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(qd2, qd)


def test_rotation_convention_matches_scipy_zyx():
    """The independent R used below is scipy's intrinsic ZYX (guards the test itself)."""
    eta = np.array([0.3, -0.4, 2.0])
    np.testing.assert_allclose(
        rot_zyx(eta), Rotation.from_euler("ZYX", eta[::-1]).as_matrix(), atol=1e-15
    )


@pytest.mark.parametrize("seed", range(5))
def test_generalized_forces_equal_jacobian_transpose_plus_body_torque(seed):
    """Acceptance 2: Q = J^T F + W^T tau_body at random states, 1e-12 relative."""
    rng = np.random.default_rng(seed)
    q = random_q(rng)
    u = rng.uniform(0, 700, 8)
    got = MODEL.generalized_forces(q, u)
    want = reference_generalized_forces(q, u)
    assert np.linalg.norm(got - want) <= 1e-12 * np.linalg.norm(want)
    # the torque rows are non-trivial (not swamped by thrust rows)
    assert np.linalg.norm(want[[5, 6, 7, 10, 11, 12]]) > 1e-2


@pytest.mark.parametrize("seed", range(3))
def test_mass_matrix_equals_independent_kinetic_energy_form(seed):
    rng = np.random.default_rng(10 + seed)
    q = random_q(rng)
    M = MODEL.mass_matrix(q)
    np.testing.assert_allclose(M, reference_mass_matrix(q), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("seed", range(3))
def test_velocity_and_gravity_terms_follow_euler_lagrange(seed):
    """bias = dM/dt qd - 1/2 d(qd^T M qd)/dq + dU/dq, by central differences of M and U."""
    rng = np.random.default_rng(20 + seed)
    q = random_q(rng)
    qd = rng.normal(0, 1.0, N_Q)
    h = 1e-6
    m_dot = np.zeros((N_Q, N_Q))
    grad_t = np.zeros(N_Q)
    grad_u = np.zeros(N_Q)
    for i in range(N_Q):
        e = np.zeros(N_Q)
        e[i] = h
        dM = (MODEL.mass_matrix(q + e) - MODEL.mass_matrix(q - e)) / (2 * h)
        m_dot += dM * qd[i]
        grad_t[i] = 0.5 * qd @ dM @ qd
        rest = np.zeros(N_Q)
        grad_u[i] = (
            MODEL.energy(join_state(q + e, rest)) - MODEL.energy(join_state(q - e, rest))
        ) / (2 * h)
    want = m_dot @ qd - grad_t + grad_u
    got = MODEL.bias_forces(q, qd)
    assert np.linalg.norm(got - want) <= 1e-7 * np.linalg.norm(want)


def test_accelerations_solve_the_equations_of_motion():
    rng = np.random.default_rng(3)
    q, qd, u = random_q(rng), rng.normal(size=N_Q), rng.uniform(300, 600, 8)
    qdd = MODEL.accelerations(q, qd, u)
    residual = MODEL.mass_matrix(q) @ qdd - (
        MODEL.generalized_forces(q, u) - MODEL.bias_forces(q, qd)
    )
    assert np.abs(residual).max() < 1e-12
    xd = MODEL.state_derivative(join_state(q, qd), u)
    np.testing.assert_array_equal(xd[0::2], qd)
    np.testing.assert_allclose(xd[1::2], qdd, rtol=0, atol=1e-13)


def test_free_fall_from_rest_with_rotors_off():
    """Closed form: a rigid formation at rest falls at g, nothing else moves."""
    q = random_q(np.random.default_rng(4))
    qdd = MODEL.accelerations(q, np.zeros(N_Q), np.zeros(8))
    want = np.zeros(N_Q)
    want[2] = -VEHICLE.gravity
    np.testing.assert_allclose(qdd, want, rtol=0, atol=1e-12)


def test_quad_positions_at_operating_point():
    q = np.zeros(N_Q)
    q[[3, 8]] = np.pi / 2
    q[4], q[9] = np.pi / 4, -np.pi / 4
    q[0:3] = [0.5, -1.0, 2.0]
    r = VEHICLE.cable_length / np.sqrt(2)
    want = np.array([[0.5 - r, -1.0, 2.0 + r], [0.5 + r, -1.0, 2.0 + r]])
    np.testing.assert_allclose(MODEL.quad_positions(join_state(q, np.zeros(N_Q))), want, atol=1e-15)


def test_simulate_is_repeated_rk4_and_rejects_fractional_durations():
    rng = np.random.default_rng(5)
    x = join_state(random_q(rng), rng.normal(0, 0.3, N_Q))
    u = rng.uniform(400, 500, 8)
    stepped = x
    for _ in range(10):
        stepped = MODEL.rk4_step(stepped, u, 1e-3)
    np.testing.assert_allclose(MODEL.simulate(x, u, 0.01, h=1e-3), stepped, rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="whole number"):
        MODEL.simulate(x, u, 0.0105, h=1e-3)


def test_energy_is_conserved_with_rotors_off():
    """Acceptance 1: rotors off, 10 s, RK4 at 1 ms: |dE| <= 1e-6 E0 (tumbling formation)."""
    q = np.zeros(N_Q)
    q[[3, 8]] = np.pi / 2 + np.array([0.1, -0.05])
    q[4], q[9] = np.pi / 4 + 0.1, -np.pi / 4 + 0.05
    q[[5, 6, 7]] = [0.1, -0.15, 0.2]
    q[[10, 11, 12]] = [-0.05, 0.1, -0.3]
    qd = np.zeros(N_Q)
    qd[0:3] = [0.3, -0.2, 0.1]
    qd[[3, 4, 8, 9]] = [0.4, -0.3, -0.2, 0.5]
    qd[[5, 6, 7, 10, 11, 12]] = [0.5, -0.4, 1.0, -0.3, 0.6, -0.8]
    x = join_state(q, qd)
    u = np.zeros(8)
    e0 = MODEL.energy(x)
    worst_beta = worst_theta = 0.0
    for _ in range(100):  # 100 x 0.1 s, checking the path stays clear of singularities
        x = MODEL.simulate(x, u, 0.1, h=1e-3)
        worst_beta = max(worst_beta, abs(x[X_INDEX["beta1"]]), abs(x[X_INDEX["beta2"]]))
        worst_theta = max(worst_theta, abs(x[X_INDEX["theta1"]]), abs(x[X_INDEX["theta2"]]))
    assert worst_beta < np.radians(85) and worst_theta < np.radians(85)
    assert abs(x[X_INDEX["z_p"]]) > 400  # it really fell for 10 s
    assert abs(MODEL.energy(x) - e0) <= 1e-6 * abs(e0)
