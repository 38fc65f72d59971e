"""Fast disturbance observer of the inner loop: world forces on the three bodies at 100 Hz.

A gust is a force on each body (sim.disturbances: quad 1, quad 2, payload, world frame, N).
Through the model it is a generalized acceleration d = G F, G (13, 9) = M(q)^-1 J(q)' at trim
(J: the bodies' positions by the 13 coordinates). Two of the nine directions are pulls along
the rigid cables, which move nothing: G has rank 7 and F is known only up to them; G F is
what the controllers use.

Each inner step the observer compares the state x (26,) with the one-step prediction of the
MPC's linear model from the previous state with the command sent, the MPC's own disturbance
``base`` (13,) and the estimate, over the inner period h:

    r = x - (A_h x_prev + B_h u + E_h (base + G F)),   F += g pinv(E_h G) r,   g = 1 - e^(-h/tau)

``excess`` = G F (13,) is the generalized acceleration beyond ``base``. Restricting the
innovation to forces keeps what no force can do (a rotor lag's torque error, on the
attitude rows) out of the estimate: on all 13 rows the 60 ms motor lag fed itself back
through the feedforward and diverged (in process).

Pure: no bus, no clock. Shapes as above; units SI.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from common.vehicle import VehicleParams
from flight.design_memo import code_digest, memoized
from flight.linearize import DiscreteModel, discretize
from flight.model import MODEL_SOURCES, PaperModel, pack_params
from flight.observer import N_COORDINATES, rate_rows

N_FORCES = 9  # world force components: quad 1 xyz, quad 2 xyz, payload xyz


def force_map(dm: DiscreteModel, vehicle: VehicleParams) -> np.ndarray:
    """G (13, 9): the generalized accelerations of a unit world force on quad 1, quad 2 and
    the payload (x, y, z each) at the model's trim, M^-1 J' (J by central differences);
    memoized (:func:`flight.design_memo.memoized`, as the trim)."""
    return memoized(
        "force_map",
        lambda *_: _solved_force_map(dm, PaperModel(vehicle)),
        pack_params(vehicle),
        np.asarray(dm.trim.x, float),
        code_digest(Path(__file__), *MODEL_SOURCES),
    )


def _solved_force_map(dm: DiscreteModel, model: PaperModel) -> np.ndarray:
    """The solve of :func:`force_map`."""
    x = np.asarray(dm.trim.x, float)
    q = x[0::2]

    def positions(coordinates: np.ndarray) -> np.ndarray:
        state = x.copy()
        state[0::2] = coordinates
        return np.concatenate([model.quad_positions(state).ravel(), coordinates[:3]])

    jacobian = np.zeros((N_FORCES, N_COORDINATES))
    step = 1e-6
    for i in range(N_COORDINATES):
        dq = np.zeros(N_COORDINATES)
        dq[i] = step
        jacobian[:, i] = (positions(q + dq) - positions(q - dq)) / (2 * step)
    return np.linalg.solve(model.mass_matrix(q), jacobian.T)


class ForceObserver:
    """Estimates the body forces beyond the MPC's disturbance at the inner period.

    ``dm``: the MPC's model about trim; ``vehicle``: its vehicle (for G only); ``period_s``:
    the inner period h; ``time_constant_s``: the estimate's filter tau.
    """

    def __init__(
        self, dm: DiscreteModel, vehicle: VehicleParams, period_s: float, time_constant_s: float
    ):
        if period_s <= 0 or time_constant_s <= 0:
            raise ValueError("force observer: period and time constant must be positive")
        n, m = dm.Bc.shape
        a, b = discretize(dm.Ac, np.hstack([dm.Bc, rate_rows(n)]), period_s)
        self._a, self._b, self._e = a, b[:, :m], b[:, m:]
        self.force_map = force_map(dm, vehicle)  # G (13, 9)
        self._project = np.linalg.pinv(self._e @ self.force_map)  # (9, 26)
        self.gain = 1.0 - math.exp(-period_s / time_constant_s)
        self._x_trim = np.asarray(dm.trim.x, float)
        self._u_trim = np.asarray(dm.trim.u, float)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the previous state."""
        self.force = np.zeros(N_FORCES)  # F (9,) N, up to the cables' pulls
        self.excess = np.zeros(N_COORDINATES)  # G F (13,)
        self._last: np.ndarray | None = None  # previous state deviation (26,)
        self._last_u: np.ndarray | None = None  # command sent since (8,) deviation

    def update(self, x: np.ndarray, base: np.ndarray) -> np.ndarray:
        """Fold in state ``x`` (26,) reached with the last :meth:`sent` command and the MPC's
        disturbance ``base`` (13,); returns ``excess`` (13,). A non-finite state is skipped
        and starts a new pair."""
        x = np.asarray(x, float)
        if not np.all(np.isfinite(x)):
            self._last = None
            return self.excess
        dx = x - self._x_trim
        if self._last is not None and self._last_u is not None:
            predicted = self._a @ self._last + self._b @ self._last_u
            predicted += self._e @ (np.asarray(base, float) + self.excess)
            self.force = self.force + self.gain * (self._project @ (dx - predicted))
            self.excess = self.force_map @ self.force
        self._last = dx
        return self.excess

    def sent(self, u: np.ndarray) -> None:
        """The command (8,) rad/s in effect until the next state."""
        self._last_u = np.asarray(u, float) - self._u_trim
