"""Steady-state target of the offset-free MPC: the trim that cancels an estimated disturbance.

For a constant generalized-acceleration disturbance d (13,) (flight.observer), find the
state and input deviations from the model's trim at which the linear model is at rest:

    Ac xs + Bc us + E d = 0,   xs = [0 on positions and all rates; angles a (10,)],

i.e. the 13 rate rows  Ac[rates, angles] a + Bc[rates] us = -d  in the 18 unknowns
(cable and Euler angles, rotor speeds). Of its solutions we take the one of least
a' Wa a + us' R us (Wa, R: the MPC's own weights on those entries), in closed form. A
rest point of the continuous model is one of its ZOH discretization too, so with the
MPC's prediction model x+ = A x + B u + B_d d it is a fixed point. The payload position
is free (the model is translation invariant): the reference sets it.
"""

from __future__ import annotations

import numpy as np

from flight.linearize import DiscreteModel

#: paper-state indices of the 10 angles (alpha, beta, phi, theta, psi of both quads)
ANGLES = np.array([6, 8, 10, 12, 14, 16, 18, 20, 22, 24])
#: paper-state indices of the 13 rates (the rows a disturbance acts on)
RATES = np.arange(1, 26, 2)


class SteadyStateTarget:
    """``solve(d) -> (dx_target (26,), du_target (8,))`` deviations from the model's trim.

    ``q_diag`` (26,), ``r_diag`` (8,): the MPC's weights (only the angle entries of Q and R
    are used); a zero angle weight is floored at ``min_weight``.
    """

    def __init__(self, dm: DiscreteModel, q_diag, r_diag, min_weight: float = 1e-6):
        m = np.hstack([dm.Ac[np.ix_(RATES, ANGLES)], dm.Bc[RATES]])  # (13, 18)
        w = np.concatenate([np.asarray(q_diag, float)[ANGLES], np.asarray(r_diag, float)])
        w_inv = 1.0 / np.maximum(w, min_weight)
        gram = (m * w_inv) @ m.T
        if np.linalg.matrix_rank(gram) < m.shape[0]:
            raise ValueError("the steady-state target is not solvable for every disturbance")
        # least-norm map: z = -W^-1 M' (M W^-1 M')^-1 d
        self._map = -(w_inv[:, None] * m.T) @ np.linalg.inv(gram)  # (18, 13)
        self._n = dm.A.shape[0]

    def solve(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target deviations for disturbance ``d`` (13,): (dx (26,), du (8,))."""
        z = self._map @ np.asarray(d, float)
        dx = np.zeros(self._n)
        dx[ANGLES] = z[: ANGLES.size]
        return dx, z[ANGLES.size :]
