"""The true trim of the paper's model: the equilibrium at given cable angles.

With zero Euler angles the paper's operating point is not an equilibrium (the
cables pull each quad inward); the quads must tilt outward. We solve for
(phi_k, theta_k) of both quads and the 8 rotor speeds (psi = 0, payload at the
origin, at rest) such that qdd = 0: 13 equations, 12 unknowns, consistent by
symmetry, solved by Levenberg-Marquardt to machine precision.

The solve is memoized (:func:`flight.design_memo.memoized`: in the process and on disk, keyed
by the vehicle's values, the angles and the source of this module and of the model): a node
that starts from the disk gets the solve's bits without it, and without importing
scipy.optimize (0.17 s of tandem-fc's start).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.vehicle import VehicleParams
from flight.design_memo import code_digest, memoized
from flight.model import MODEL_SOURCES, N_Q, Q_INDEX, PaperModel, join_state

# what besides the inputs makes the solve's bits: this code and the model's
_CODE_DIGEST = code_digest(Path(__file__), *MODEL_SOURCES)


@dataclass(frozen=True)
class Trim:
    """Equilibrium: q (13,), x (26,) paper order, u (8,) rad/s, residual = |qdd| at trim."""

    q: np.ndarray
    x: np.ndarray
    u: np.ndarray
    residual: float


_TILT = ("phi1", "theta1", "phi2", "theta2")


def solve_trim(
    vehicle: VehicleParams,
    alpha_rad: float = math.pi / 2,
    beta_rad: tuple[float, float] = (math.pi / 4, -math.pi / 4),
) -> Trim:
    """Root-find phi, theta per quad and the 8 rotor speeds so that qdd = 0 (psi = 0),
    memoized as one array [q (13,), u (8,), residual] (each call its own copy)."""
    inputs = np.array([*dataclasses.astuple(vehicle), alpha_rad, *beta_rad], dtype=float)
    packed = memoized(
        "trim", lambda *_: _solved(vehicle, alpha_rad, beta_rad), inputs, _CODE_DIGEST
    )
    q, u, residual = packed[:N_Q], packed[N_Q:-1], float(packed[-1])
    return Trim(q=q, x=join_state(q, np.zeros(N_Q)), u=u, residual=residual)


def _solved(vehicle: VehicleParams, alpha_rad: float, beta_rad: tuple[float, float]) -> np.ndarray:
    """The solve: [q (13,), u (8,), residual]."""
    from scipy.optimize import least_squares  # (a miss only: 0.17 s of imports)

    model = PaperModel(vehicle)
    q0 = np.zeros(N_Q)
    for k, beta in enumerate(beta_rad, start=1):
        q0[Q_INDEX[f"alpha{k}"]] = alpha_rad
        q0[Q_INDEX[f"beta{k}"]] = beta
    tilt_idx = [Q_INDEX[n] for n in _TILT]
    zero = np.zeros(N_Q)

    def unpack(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = q0.copy()
        q[tilt_idx] = z[:4]
        return q, z[4:]

    def residual(z: np.ndarray) -> np.ndarray:
        q, u = unpack(z)
        return model.accelerations(q, zero, u)

    total_mass = 2 * vehicle.quad_mass + vehicle.payload_mass
    hover = math.sqrt(total_mass * vehicle.gravity / (8 * vehicle.thrust_coefficient))
    z0 = np.concatenate([np.zeros(4), np.full(8, hover)])
    sol = least_squares(residual, z0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    q, u = unpack(sol.x)
    return np.concatenate([q, u, [np.linalg.norm(residual(sol.x))]])
