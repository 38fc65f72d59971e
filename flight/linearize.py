"""Linearization of the paper's model about the true trim and exact ZOH discretization.

``dx/dt ~= Ac (x - x_trim) + Bc (u - u_trim)`` with x in the paper's 26-state
order and u the 8 rotor speeds (rad/s); ``x_{k+1} - x_trim = A (x_k - x_trim) +
B (u_k - u_trim)`` at the controller period.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.vehicle import VehicleParams
from flight.design_memo import code_digest, expm, memoized
from flight.model import MODEL_SOURCES, N_U, N_X, PaperModel, pack_params
from flight.trim import Trim, solve_trim

#: complex-step size (any tiny value works: no subtraction, no cancellation)
COMPLEX_STEP = 1e-30


@dataclass(frozen=True)
class DiscreteModel:
    """ZOH model at dt_s: A (26,26), B (26,8); continuous Ac (26,26), Bc (26,8); about trim."""

    A: np.ndarray
    B: np.ndarray
    trim: Trim
    dt_s: float
    Ac: np.ndarray
    Bc: np.ndarray


def linearize(model: PaperModel, trim: Trim) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (Ac (26,26), Bc (26,8)) of state_derivative at (trim.x, trim.u).

    Complex-step differentiation, ``df/dz_i = Im f(z + i h e_i) / h`` with
    h = 1e-30, through the same compiled equations: exact to round-off (~1e-16
    relative per entry; no truncation, no cancellation). The tests check it
    against central differences and Bc against the closed form
    ``2 w_j M^-1 Q(e_j)`` (the forces are quadratic in each rotor speed).
    """
    x0 = trim.x.astype(complex)
    u0 = trim.u.astype(complex)
    Ac = np.empty((N_X, N_X))
    Bc = np.empty((N_X, N_U))
    for i in range(N_X):
        x = x0.copy()
        x[i] += 1j * COMPLEX_STEP
        Ac[:, i] = model.state_derivative_complex(x, u0).imag / COMPLEX_STEP
    for j in range(N_U):
        u = u0.copy()
        u[j] += 1j * COMPLEX_STEP
        Bc[:, j] = model.state_derivative_complex(x0, u).imag / COMPLEX_STEP
    return Ac, Bc


def discretize(Ac: np.ndarray, Bc: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order hold: expm([[Ac, Bc], [0, 0]] dt) = [[A, B], [0, I]]."""
    n, m = Bc.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = Ac
    block[:n, n:] = Bc
    phi = expm(block * dt_s)
    return phi[:n, :n].copy(), phi[:n, n:].copy()


def discrete_model(vehicle: VehicleParams, dt_s: float) -> DiscreteModel:
    """Trim (alpha = 90 deg, beta = +-45 deg, psi = 0), linearize, ZOH at dt_s (s). The
    Jacobians are memoized as the trim is (:func:`flight.design_memo.memoized`): a start from
    the disk makes no model and imports no numba."""
    trim = solve_trim(vehicle)
    jacobians = memoized(
        "linearize",
        lambda *_: np.hstack(linearize(PaperModel(vehicle), trim)),
        pack_params(vehicle),
        trim.x,
        trim.u,
        code_digest(Path(__file__), *MODEL_SOURCES),
    )
    Ac, Bc = jacobians[:, :N_X].copy(), jacobians[:, N_X:].copy()
    A, B = discretize(Ac, Bc, dt_s)
    return DiscreteModel(A=A, B=B, trim=trim, dt_s=float(dt_s), Ac=Ac, Bc=Bc)
