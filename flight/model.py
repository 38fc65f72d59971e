"""The paper's Euler-Lagrange model of two quadrotors carrying a point-mass payload.

Generalized coordinates (13), docs/architecture.md (Two models, Conventions)::

    q = [xP, yP, zP, alpha1, beta1, phi1, theta1, psi1, alpha2, beta2, phi2, theta2, psi2]

(m, rad). The state (26) is in the paper's order, each coordinate followed by
its rate: ``x = [xP, dxP, yP, dyP, ..., psi2, dpsi2]``. Inputs ``u`` are the 8
rotor speeds in rad/s (quad 1 rotors 1-4, then quad 2 rotors 1-4).

World frame z up, gravity along -z. Cable unit vector payload -> quad k:
``rho_k = [-sin b, -cos a cos b, sin a cos b]``, ``xi_Qk = xi_P + L_r rho_k``.
Attitude: ZYX Euler angles, body->world ``R = Rz(psi) Ry(theta) Rx(phi)``,
body rates ``Omega = W(phi, theta) d(eta)/dt`` (paper eq. 1).

Hand derivation, ``M(q) qdd = f(q, qd, u) = Q(q, u) - c(q, qd) - G(q)``:

- ``M = mP J_P^T J_P + sum_k mQ J_Qk^T J_Qk + W_k^T I W_k``; the Euler-angle
  blocks are decoupled from the payload/cable block (the quads are point masses
  at the cable ends, attitude only adds rotational energy).
- velocity-product terms: for each quad ``mQ J_Qk^T a_k`` with
  ``a_k = L_r (rho_aa da^2 + 2 rho_ab da db + rho_bb db^2)``, and for each
  attitude ``W^T (I dW/dt deta + Omega x I Omega)``.
- rotor forces (eq. 4-5) by virtual work with the forces held fixed:
  ``Q_i = sum_j F_j . d(xi_j)/d(q_i)`` over the 8 rotor points, using the
  analytic rotor-point Jacobians (cable-end Jacobian plus ``L_Q dR/d(eta) s_j``).

The hot path is numba-compiled and cached on disk (:mod:`flight.model_kernels`), imported when
a :class:`PaperModel` is made: the constants and state helpers here need no numba (a lockstep
tandem-fc flying on the truth takes its model's Jacobians from the design memo and imports
none). The first call in a fresh environment compiles the kernels (a few seconds), later
processes load the cache.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.vehicle import VehicleParams

N_Q = 13
N_X = 26
N_U = 8

COORDINATES = (
    "x_p",
    "y_p",
    "z_p",
    "alpha1",
    "beta1",
    "phi1",
    "theta1",
    "psi1",
    "alpha2",
    "beta2",
    "phi2",
    "theta2",
    "psi2",
)
#: index of each generalized coordinate in q (13)
Q_INDEX = {name: i for i, name in enumerate(COORDINATES)}
#: name of each state entry, paper order: coordinate then its rate (suffix "_dot")
STATE_NAMES = tuple(n for c in COORDINATES for n in (c, c + "_dot"))
#: index of each state entry in x (26), e.g. X_INDEX["beta2"] == 18, X_INDEX["psi1_dot"] == 15
X_INDEX = {name: i for i, name in enumerate(STATE_NAMES)}
#: state indices of the payload position (3) and velocity (3)
X_PAYLOAD_POS = np.array([0, 2, 4])
X_PAYLOAD_VEL = np.array([1, 3, 5])
#: first q index of quad k's block [alpha, beta, phi, theta, psi], k = 0, 1
QUAD_Q_OFFSET = (3, 8)


#: the files whose code makes the model's numbers (for memoized solves on it)
MODEL_SOURCES = (Path(__file__), Path(__file__).with_name("model_kernels.py"))


def split_state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paper-order state (..., 26) -> (q (..., 13), qdot (..., 13)) as copies."""
    x = np.asarray(x, dtype=float)
    return x[..., 0::2].copy(), x[..., 1::2].copy()


def join_state(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """(q (..., 13), qdot (..., 13)) -> paper-order state (..., 26)."""
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    x = np.empty(q.shape[:-1] + (N_X,))
    x[..., 0::2] = q
    x[..., 1::2] = qdot
    return x


def pack_params(vehicle: VehicleParams) -> np.ndarray:
    """The vehicle parameters as the float vector (10,) the compiled kernels take, in
    :mod:`flight.model_kernels`' ``_P_*`` order."""
    return np.array(
        [
            vehicle.quad_mass,
            vehicle.payload_mass,
            vehicle.inertia_xx,
            vehicle.inertia_yy,
            vehicle.inertia_zz,
            vehicle.gravity,
            vehicle.arm_length,
            vehicle.cable_length,
            vehicle.thrust_coefficient,
            vehicle.horizontal_coefficient,
        ]
    )


class PaperModel:
    """The paper's EL model: M(q) qdd = f(q, qd, u). Arrays in, float64 arrays out."""

    def __init__(self, vehicle: VehicleParams):
        from flight import model_kernels  # (numba: imported by whoever makes a model)

        self.vehicle = vehicle
        self._p = pack_params(vehicle)
        self._k = model_kernels

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) (13, 13), symmetric positive definite."""
        return self._k._mass_matrix(_vec(q, N_Q), self._p)

    def generalized_forces(self, q, u) -> np.ndarray:
        """Rotor generalized forces Q(q, u) (13,) by virtual work; u in rad/s."""
        return self._k._generalized_forces(_vec(q, N_Q), _vec(u, N_U), self._p)

    def bias_forces(self, q, qdot) -> np.ndarray:
        """Velocity-product plus gravity terms c(q, qd) + G(q) (13,): f = Q - bias."""
        return self._k._bias(_vec(q, N_Q), _vec(qdot, N_Q), self._p)

    def accelerations(self, q, qdot, u) -> np.ndarray:
        """qdd (13,) from M(q) qdd = Q(q, u) - c(q, qd) - G(q)."""
        return self._k._accelerations(_vec(q, N_Q), _vec(qdot, N_Q), _vec(u, N_U), self._p)

    def state_derivative(self, x, u) -> np.ndarray:
        """dx/dt (26,), paper order."""
        return self._k._state_derivative(_vec(x, N_X), _vec(u, N_U), self._p)

    def state_derivative_complex(self, x, u) -> np.ndarray:
        """dx/dt (26,) for complex x (26,), u (8,): the same equations, for complex-step derivatives."""
        x = np.ascontiguousarray(x, dtype=np.complex128)
        u = np.ascontiguousarray(u, dtype=np.complex128)
        if x.shape != (N_X,) or u.shape != (N_U,):
            raise ValueError(f"expected shapes ({N_X},), ({N_U},), got {x.shape}, {u.shape}")
        return self._k._state_derivative(x, u, self._p)

    def energy(self, x) -> float:
        """Kinetic plus potential energy (J); potential zero at z = 0."""
        return float(self._k._energy(_vec(x, N_X), self._p))

    def rk4_step(self, x, u, h: float) -> np.ndarray:
        """One classical RK4 step of length h (s) with u held; returns the new state (26,)."""
        return self._k._rk4_step(_vec(x, N_X), _vec(u, N_U), float(h), self._p)

    def simulate(self, x0, u, duration_s: float, h: float = 1e-3) -> np.ndarray:
        """Final state (26,) after duration_s of RK4 steps h with u held.

        duration_s must be a whole number of steps (to 1e-9 of a step).
        """
        n = duration_s / h
        steps = round(n)
        if steps < 0 or abs(n - steps) > 1e-9 * max(1.0, n):
            raise ValueError(f"duration_s={duration_s} is not a whole number of steps h={h}")
        return self._k._simulate(_vec(x0, N_X), _vec(u, N_U), float(h), steps, self._p)

    def quad_positions(self, x) -> np.ndarray:
        """World positions (2, 3) of the quad centres, xi_P + L_r rho_k."""
        return self._k._quad_positions(_vec(x, N_X), self._p)


def _vec(a, n: int) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64)
    if out.shape != (n,):
        raise ValueError(f"expected shape ({n},), got {out.shape}")
    return out
