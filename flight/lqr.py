"""Discrete LQR on the paper's ZOH model: DARE gain, same Q and R as the MPC."""

from __future__ import annotations

import numpy as np

from flight.design_memo import solve_discrete_are
from flight.linearize import DiscreteModel


class LqrController:
    """u = u_trim - K (x - x_ref), clipped to [u_min, u_max] rad/s.

    dm: the discrete model about trim; q_diag (26,) state weights in the paper
    order; r_diag (8,) weights on rotor-speed deviations from trim (rad/s);
    u_min, u_max: scalars or (8,) arrays (rad/s).
    """

    def __init__(self, dm: DiscreteModel, q_diag, r_diag, u_min, u_max):
        Q = np.diag(np.asarray(q_diag, dtype=float))
        R = np.diag(np.asarray(r_diag, dtype=float))
        if Q.shape != (dm.A.shape[0],) * 2 or R.shape != (dm.B.shape[1],) * 2:
            raise ValueError("q_diag must have 26 entries and r_diag 8")
        P = solve_discrete_are(dm.A, dm.B, Q, R)
        #: feedback gain (8, 26), rad/s per state unit
        self.K = np.linalg.solve(R + dm.B.T @ P @ dm.B, dm.B.T @ P @ dm.A)
        #: Riccati solution (26, 26)
        self.P = P
        #: max |eig(A - B K)| of the unclipped loop
        self.closed_loop_spectral_radius = float(
            np.max(np.abs(np.linalg.eigvals(dm.A - dm.B @ self.K)))
        )
        self.u_trim = dm.trim.u.copy()
        self.u_min = np.broadcast_to(np.asarray(u_min, dtype=float), self.u_trim.shape).copy()
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), self.u_trim.shape).copy()

    def control(self, x, x_ref) -> np.ndarray:
        """Rotor speeds (8,) rad/s for state x (26,) tracking x_ref (26,), clipped."""
        dx = np.asarray(x, dtype=float) - np.asarray(x_ref, dtype=float)
        return np.clip(self.u_trim - self.K @ dx, self.u_min, self.u_max)
