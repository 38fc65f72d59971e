"""The answer of one tracking-QP solve, whichever formulation and solver produced it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class QpSolution:
    """One solve of a tracking QP (flight.mpc.TrackingQp or flight.qp_condensed.CondensedQp),
    in deviation coordinates about trim."""

    status: str  # solver status name, e.g. "PIQP_SOLVED", "DAQP_OPTIMAL"
    solved: bool  # the solver reports an optimal (possibly soft-violating) answer
    dx: np.ndarray  # (N+1, n) predicted state deviations
    du: np.ndarray  # (N, m) input deviations, input units
    slack: np.ndarray  # (N, n_soft) soft-bound violations of stages 1..N
    cost: float  # the QP's objective, constants included
    iterations: int
