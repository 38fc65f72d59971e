"""The two control laws behind one call: ``control(x, x_ref, u_prev) -> ControlResult``.

x (26,) paper state, x_ref (N+1, 26) reference over the horizon, u_prev (8,) the rotor
speeds applied last tick (rad/s). The LQR uses only x_ref[0] and reports no prediction.
"""

from __future__ import annotations

import time

import numpy as np

from flight.lqr import LqrController
from flight.mpc import ControlResult, MpcController


class MpcLaw:
    def __init__(self, mpc: MpcController, trim_u):
        self.mpc = mpc
        self.trim_u = np.asarray(trim_u, dtype=float)

    def control(self, x, x_ref, u_prev) -> ControlResult:
        return self.mpc.solve(x, x_ref, u_prev)


class LqrLaw:
    def __init__(self, lqr: LqrController):
        self.lqr = lqr
        self.trim_u = lqr.u_trim

    def control(self, x, x_ref, u_prev) -> ControlResult:
        start = time.perf_counter()
        u = self.lqr.control(x, x_ref[0])
        return ControlResult(
            u=u,
            predicted_states=None,
            status="solved",
            fallback=False,
            qp_status="not_run",
            cost=float("nan"),
            max_slack=0.0,
            solve_time_s=time.perf_counter() - start,
            iterations=0,
        )


def build_laws(dm, cfg, vehicle) -> dict:
    """Both laws on the same discrete model and weights: {"mpc": ..., "lqr": ...}."""
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    return {
        "mpc": MpcLaw(MpcController(dm, cfg, lo, hi), dm.trim.u),
        "lqr": LqrLaw(LqrController(dm, cfg.q_diag, cfg.r_diag, lo, hi)),
    }
