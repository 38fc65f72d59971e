"""The data of one tracking QP (the objective in flight/mpc.py), shared by both formulations:
:class:`flight.mpc.TrackingQp` (sparse, piqp) and :class:`flight.qp_condensed.CondensedQp`
(condensed, DAQP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingProblem:
    """One LTI tracking QP in deviations about trim (n states, m inputs).

    ``A`` (n, n), ``B`` (n, m): the discrete model; ``q``, ``qf`` (n, n), ``r`` (m, m): diagonal
    stage, terminal and input weights; ``horizon`` N stages. ``soft_index`` (k,) state indices
    with deviation bounds ``soft_lower``/``soft_upper`` (k,) (+-inf for a one-sided bound),
    softened with slacks weighted ``slack_l1`` (linear) and ``slack_quadratic``. ``du_min``,
    ``du_max`` (m,): the input deviation box; ``du_step_max`` the per-tick change bound or
    None. ``n_lin_rows``: rows per stage given per solve (the safety set), 0 for none.
    """

    A: np.ndarray
    B: np.ndarray
    q: np.ndarray
    qf: np.ndarray
    r: np.ndarray
    horizon: int
    soft_index: np.ndarray
    soft_lower: np.ndarray
    soft_upper: np.ndarray
    du_min: np.ndarray
    du_max: np.ndarray
    du_step_max: float | None
    slack_l1: float
    slack_quadratic: float
    n_lin_rows: int = 0

    def __post_init__(self) -> None:  # the index as int, every bound as float arrays
        object.__setattr__(self, "soft_index", np.asarray(self.soft_index, int))
        for name in ("soft_lower", "soft_upper"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), float))
