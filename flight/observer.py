"""Disturbance observer of the offset-free MPC: a constant generalized acceleration.

Disturbance model (paper state order, deviations from trim, one controller period dt):

    x_{k+1} = A x_k + B u_k + B_d d_k,    d_{k+1} = d_k,

``d`` (13,) is an unknown constant acceleration added to every generalized coordinate's
rate row (m/s^2 on the payload, rad/s^2 on the angles): what a payload/quad mass error,
a constant wind or a thrust-coefficient error look like to the paper's model. ``B_d``
(26, 13) is its exact zero-order-hold integral over dt. The full state is measured, so the
filter is the steady-state Kalman filter of the random-walk disturbance with white
measurement noise: the innovation is the one-step prediction error projected on B_d by
least squares, and d moves towards it with a first-order gain 1 - exp(-dt / tau).
"""

from __future__ import annotations

import math

import numpy as np

from flight.linearize import DiscreteModel, discretize

N_COORDINATES = 13


def disturbance_input_matrix(dm: DiscreteModel) -> np.ndarray:
    """B_d (26, 13): the ZOH effect over dm.dt_s of a constant acceleration on each rate row."""
    e = np.zeros((dm.Ac.shape[0], N_COORDINATES))
    e[1::2] = np.eye(N_COORDINATES)
    return discretize(dm.Ac, e, dm.dt_s)[1]


class DisturbanceObserver:
    """Estimates ``d`` (13,) from consecutive ticks' states and the inputs applied between.

    ``time_constant_s``: how fast the estimate follows a step of the disturbance (s);
    ``max_innovation``: innovations larger than this (any entry, SI units of d) are not
    from a constant disturbance but from a gap in the ticks or a restart: the observer
    restarts from zero instead of learning them.
    """

    def __init__(self, dm: DiscreteModel, time_constant_s: float, max_innovation: float):
        if time_constant_s <= 0 or max_innovation <= 0:
            raise ValueError("time_constant_s and max_innovation must be positive")
        self._A, self._B = np.asarray(dm.A), np.asarray(dm.B)
        self._x_trim, self._u_trim = np.asarray(dm.trim.x), np.asarray(dm.trim.u)
        self.input_matrix = disturbance_input_matrix(dm)
        self._project = np.linalg.pinv(self.input_matrix)
        self.gain = 1.0 - math.exp(-dm.dt_s / time_constant_s)
        self.max_innovation = float(max_innovation)
        self.restarts = 0  # innovations refused as too large (gap or restart in the ticks)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the previous tick."""
        self.estimate = np.zeros(N_COORDINATES)
        self._last_dx: np.ndarray | None = None  # state deviation (26,) of the last tick

    def update(self, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Fold in the state ``x`` (26,) reached from the last tick's state while ``u_prev``
        (8,) rad/s was applied; returns the estimate d (13,). Non-finite input is skipped
        (and the next tick starts a new pair)."""
        x, u_prev = np.asarray(x, float), np.asarray(u_prev, float)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u_prev))):
            self._last_dx = None
            return self.estimate
        dx = x - self._x_trim
        if self._last_dx is not None:
            du = u_prev - self._u_trim
            predicted = self._A @ self._last_dx + self._B @ du + self.input_matrix @ self.estimate
            innovation = self._project @ (dx - predicted)
            if np.max(np.abs(innovation)) > self.max_innovation:
                self.restarts += 1
                self.estimate = np.zeros(N_COORDINATES)
            else:
                self.estimate = self.estimate + self.gain * innovation
        self._last_dx = dx
        return self.estimate

    def model_disturbance(self) -> np.ndarray:
        """B_d d (26,): the additive per-tick term of the MPC's prediction model."""
        return self.input_matrix @ self.estimate
