"""Trim, linearization, ZOH discretization, controllability and LQR against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.design import controllability_rank, spectral_radius
from flight.linearize import discrete_model, discretize
from flight.lqr import LqrController
from flight.model import N_Q, N_X, Q_INDEX, X_INDEX, X_PAYLOAD_POS, PaperModel, join_state
from flight.trim import solve_trim

VEHICLE = load_vehicle()
MODEL = PaperModel(VEHICLE)
CFG = load_controller_config()
CONTROL_PERIOD_S = load_timing().control_period_s


@pytest.fixture(scope="module")
def dm():
    return discrete_model(VEHICLE, CONTROL_PERIOD_S)


def closed_form_tilt_rad(beta_rad: float) -> float:
    """Quad k carries half the payload weight along its cable: tan(theta) = (mP/2) tan(beta) / (mQ + mP/2)."""
    mp, mq = VEHICLE.payload_mass, VEHICLE.quad_mass
    return math.atan((mp / 2) * math.tan(beta_rad) / (mq + mp / 2))


def test_trim_matches_the_closed_form():
    """Acceptance 3."""
    trim = solve_trim(VEHICLE)
    deg = np.degrees(trim.q)
    assert deg[Q_INDEX["theta1"]] == pytest.approx(-8.7462, abs=1e-4)
    assert deg[Q_INDEX["theta2"]] == pytest.approx(8.7462, abs=1e-4)
    tilt = closed_form_tilt_rad(math.pi / 4)
    assert trim.q[Q_INDEX["theta2"]] == pytest.approx(tilt, abs=1e-12)
    for name in ("phi1", "phi2", "psi1", "psi2"):
        assert abs(deg[Q_INDEX[name]]) < 1e-9
    np.testing.assert_allclose(trim.u, 449.01, atol=0.01)
    # vertical balance: 8 kF w^2 cos(theta) = (2 mQ + mP) g
    weight = (2 * VEHICLE.quad_mass + VEHICLE.payload_mass) * VEHICLE.gravity
    thrust = VEHICLE.thrust_coefficient * np.sum(trim.u**2) * math.cos(tilt)
    assert thrust == pytest.approx(weight, rel=1e-12)
    assert trim.residual < 1e-9
    np.testing.assert_array_equal(trim.x[0::2], trim.q)
    np.testing.assert_array_equal(trim.x[1::2], 0.0)


def test_trim_at_other_cable_angles_matches_the_closed_form():
    beta = math.radians(40)
    trim = solve_trim(VEHICLE, alpha_rad=math.pi / 2, beta_rad=(beta, -beta))
    assert trim.residual < 1e-9
    assert trim.q[Q_INDEX["theta1"]] == pytest.approx(-closed_form_tilt_rad(beta), abs=1e-10)
    assert trim.q[Q_INDEX["beta2"]] == -beta
    assert np.linalg.norm(MODEL.accelerations(trim.q, np.zeros(N_Q), trim.u)) < 1e-9


def test_zero_tilt_with_equal_rotors_is_not_an_equilibrium():
    """Acceptance 3: the paper's operating point (Euler angles zero) is not a trim."""
    q = solve_trim(VEHICLE).q.copy()
    q[[Q_INDEX["theta1"], Q_INDEX["theta2"]]] = 0.0

    def accel_norm(w: float) -> float:
        return float(np.linalg.norm(MODEL.accelerations(q, np.zeros(N_Q), np.full(8, w))))

    best = minimize_scalar(accel_norm, bounds=(0.0, 700.0), method="bounded")
    assert best.fun > 1.0


def test_linearization_input_jacobian_matches_the_closed_form(dm):
    """Forces are quadratic in each rotor speed: dqdd/dw_j = 2 w_j M^-1 Q(e_j)."""
    trim = dm.trim
    M = MODEL.mass_matrix(trim.q)
    for j in range(8):
        unit = np.zeros(8)
        unit[j] = 1.0
        want = 2 * trim.u[j] * np.linalg.solve(M, MODEL.generalized_forces(trim.q, unit))
        np.testing.assert_allclose(dm.Bc[1::2, j], want, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(dm.Bc[0::2], 0.0)


def test_linearization_state_jacobian_structure_and_finite_differences(dm):
    Ac = dm.Ac
    # kinematics: d(q)/dt = qdot exactly
    for i in range(N_Q):
        want = np.zeros(N_X)
        want[2 * i + 1] = 1.0
        np.testing.assert_array_equal(Ac[2 * i], want)
    # translation invariance: nothing depends on the payload position
    np.testing.assert_array_equal(Ac[:, X_PAYLOAD_POS], 0.0)
    # a fourth-order central difference agrees to its own accuracy (~1e-10)
    h = 1e-3
    fd = np.empty_like(Ac)
    for i in range(N_X):
        e = np.zeros(N_X)
        e[i] = h

        def f(s, e=e):
            return MODEL.state_derivative(dm.trim.x + s * e, dm.trim.u)

        fd[:, i] = (8 * (f(1) - f(-1)) - (f(2) - f(-2))) / (12 * h)
    np.testing.assert_allclose(Ac, fd, rtol=0, atol=1e-8)
    # the tilt couples to the payload: pitching quad 1 accelerates the payload along x
    assert abs(Ac[X_INDEX["x_p_dot"], X_INDEX["theta1"]]) > 0.1


def test_zoh_matches_integrating_the_linear_system(dm):
    """A, B against RK4 (1e-4 s) of d/dt [x; u] = [[Ac, Bc], [0, 0]] [x; u] over dt."""
    n_steps = 2000
    h = dm.dt_s / n_steps
    top = np.hstack([dm.Ac, dm.Bc])
    Z = np.vstack([np.eye(N_X), np.zeros((8, N_X))])
    Z = np.hstack([Z, np.vstack([np.zeros((N_X, 8)), np.eye(8)])])

    def rhs(z):
        return np.vstack([top @ z, np.zeros((8, z.shape[1]))])

    for _ in range(n_steps):
        k1 = rhs(Z)
        k2 = rhs(Z + 0.5 * h * k1)
        k3 = rhs(Z + 0.5 * h * k2)
        k4 = rhs(Z + h * k3)
        Z = Z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(dm.A, Z[:N_X, :N_X], rtol=0, atol=1e-10)
    np.testing.assert_allclose(dm.B, Z[:N_X, N_X:], rtol=0, atol=1e-12)
    A2, B2 = discretize(dm.Ac, dm.Bc, 2 * dm.dt_s)
    np.testing.assert_allclose(A2, dm.A @ dm.A, rtol=0, atol=1e-10)
    np.testing.assert_allclose(B2, dm.A @ dm.B + dm.B, rtol=0, atol=1e-12)


def test_discrete_model_predicts_the_nonlinear_model_to_second_order(dm):
    """One controller period from trim + small deviation: error shrinks 4x when it halves."""
    rng = np.random.default_rng(7)
    dx = rng.normal(size=N_X) * 1e-3
    dx[X_PAYLOAD_POS] = 0.0
    du = rng.normal(size=8) * 2.0
    errors, motions = [], []
    for scale in (1.0, 0.5):
        x_next = MODEL.simulate(dm.trim.x + scale * dx, dm.trim.u + scale * du, dm.dt_s, h=1e-3)
        pred = dm.trim.x + dm.A @ (scale * dx) + dm.B @ (scale * du)
        errors.append(np.linalg.norm(x_next - pred))
        motions.append(np.linalg.norm(x_next - dm.trim.x))
    assert errors[0] < 1e-2 * motions[0]
    assert 3.5 < errors[0] / errors[1] < 4.5


def test_controllability_rank_is_full_and_the_rank_test_sees_deficiency(dm):
    """Acceptance 4 (rank 26), and the rank function itself on a known deficient system."""
    assert controllability_rank(dm.A, dm.B) == N_X
    # drop quad 2's rotors: quad 2's yaw is then unreachable (and more)
    assert controllability_rank(dm.A, dm.B[:, :4]) < N_X
    # a block-diagonal system whose second block has no input: rank = first block only
    A = np.block([[dm.A, np.zeros((N_X, 2))], [np.zeros((2, N_X)), np.array([[1.0, 0.2], [0, 1]])]])
    B = np.vstack([dm.B, np.zeros((2, 8))])
    assert controllability_rank(A, B) == N_X


def test_lqr_is_stabilizing_and_solves_the_riccati_equation(dm):
    """Acceptance 4: closed-loop spectral radius < 1; K from the DARE."""
    lqr = LqrController(
        dm, CFG.q_diag, CFG.r_diag, VEHICLE.rotor_speed_min, VEHICLE.rotor_speed_max
    )
    assert lqr.closed_loop_spectral_radius < 1.0
    assert lqr.closed_loop_spectral_radius == pytest.approx(spectral_radius(dm.A - dm.B @ lqr.K))
    assert spectral_radius(dm.A) >= 1.0 - 1e-12  # open loop is not asymptotically stable
    A, B, P = dm.A, dm.B, lqr.P
    Q, R = np.diag(CFG.q_diag), np.diag(CFG.r_diag)
    riccati = A.T @ P @ A - P + Q - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    assert np.abs(riccati).max() < 1e-6 * np.abs(P).max()


def test_lqr_control_law_and_clipping(dm):
    lqr = LqrController(
        dm, CFG.q_diag, CFG.r_diag, VEHICLE.rotor_speed_min, VEHICLE.rotor_speed_max
    )
    np.testing.assert_allclose(lqr.control(dm.trim.x, dm.trim.x), dm.trim.u, rtol=0, atol=1e-12)
    ref = dm.trim.x.copy()
    ref[X_INDEX["z_p"]] += 1e-3
    np.testing.assert_allclose(
        lqr.control(dm.trim.x, ref), dm.trim.u + lqr.K[:, X_INDEX["z_p"]] * 1e-3
    )
    far = dm.trim.x.copy()
    far[X_INDEX["x_p"]] += 100.0  # 100 m step: saturates
    u = lqr.control(dm.trim.x, far)
    assert u.min() >= VEHICLE.rotor_speed_min and u.max() <= VEHICLE.rotor_speed_max
    assert np.any(u == VEHICLE.rotor_speed_max) or np.any(u == VEHICLE.rotor_speed_min)


def test_lqr_holds_hover_on_the_nonlinear_model(dm):
    """5 Hz LQR from a small offset returns the nonlinear plant to the reference."""
    lqr = LqrController(
        dm, CFG.q_diag, CFG.r_diag, VEHICLE.rotor_speed_min, VEHICLE.rotor_speed_max
    )
    x = dm.trim.x.copy()
    x[X_INDEX["x_p"]] += 0.05
    x[X_INDEX["z_p"]] -= 0.05
    for _ in range(75):  # 15 s
        x = MODEL.simulate(x, lqr.control(x, dm.trim.x), dm.dt_s, h=2e-3)
    assert np.abs(x[X_PAYLOAD_POS] - dm.trim.x[X_PAYLOAD_POS]).max() < 1e-3


def test_trim_state_is_consistent_with_join_state():
    trim = solve_trim(VEHICLE)
    np.testing.assert_array_equal(trim.x, join_state(trim.q, np.zeros(N_Q)))
