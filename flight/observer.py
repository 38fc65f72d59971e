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

:meth:`DisturbanceObserver.predict` is the same model over any other duration (exact ZOH of
the continuous linear model with the estimate): the real-time fc predicts the state it solves
for over the command's lead with it (flight.rt_schedule.CommandSchedule.predict_to), so that
the observer and the MPC see states predicted by their own model. Measured in process
(tests/inprocess_loop.py, 0.1 s lead, payload x1.2 + 1 N wind, hover): the nominal nonlinear
predictor left a 71 mm steady offset, itself plus B_d(lead) d 7.8 mm (the nonlinear model's
drift at the disturbed rest point is not the linear one's), this model 1.1 mm.
"""

from __future__ import annotations

import math

import numpy as np

from flight.linearize import DiscreteModel, discretize

N_COORDINATES = 13


PREDICTION_CACHE = 512  # durations (us) whose ZOH matrices DisturbanceObserver.predict keeps
ZOH_BITS = 24  # DisturbanceObserver.predict: durations up to 2^24 us (16.7 s)


def rate_rows(n_states: int) -> np.ndarray:
    """E (n, 13): a generalized acceleration enters each coordinate's rate row."""
    e = np.zeros((n_states, N_COORDINATES))
    e[1::2] = np.eye(N_COORDINATES)
    return e


def disturbance_input_matrix(dm: DiscreteModel) -> np.ndarray:
    """B_d (26, 13): the ZOH effect over dm.dt_s of a constant acceleration on each rate row."""
    return discretize(dm.Ac, rate_rows(dm.Ac.shape[0]), dm.dt_s)[1]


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
        self._powers = _zoh_powers(dm.Ac, np.hstack([dm.Bc, rate_rows(dm.Ac.shape[0])]))
        self.model = dm
        self._A, self._B = np.asarray(dm.A), np.asarray(dm.B)
        self._zoh: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # us -> (A, [B B_d])
        self._x_trim, self._u_trim = np.asarray(dm.trim.x), np.asarray(dm.trim.u)
        self.input_matrix = disturbance_input_matrix(dm)
        self._project = np.linalg.pinv(self.input_matrix)
        self.time_constant_s = float(time_constant_s)
        self.gain = 1.0 - math.exp(-dm.dt_s / time_constant_s)
        self._projections: dict[int, np.ndarray] = {}  # us -> pinv(B_d over that long)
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

    def observe(self, x: np.ndarray, predicted: np.ndarray, duration_s: float) -> np.ndarray:
        """Fold in a measured state ``x`` (26,) against this model's prediction of it
        ``predicted`` (26,) from the last measured state ``duration_s`` before (to the
        microsecond), with the rotor speeds the sim held meanwhile and the current estimate
        (:meth:`predict`): the real-time fc's states are not a control period apart, and the
        state a tick solves for is itself a prediction (learning from it fed the estimate
        back into its own measurement; state noise then drove the payload's swing).
        Returns the estimate d (13,); non-finite input is skipped."""
        x, predicted = np.asarray(x, float), np.asarray(predicted, float)
        us = round(duration_s * 1e6)
        self._last_dx = None  # (the tick-by-tick pairing of update() starts afresh after)
        if us <= 0 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(predicted))):
            return self.estimate
        project = self._projections.get(us)
        if project is None:
            if len(self._projections) >= PREDICTION_CACHE:
                self._projections.clear()
            b_d = self._zoh_at(us)[1][:, self._B.shape[1] :]
            project = self._projections[us] = np.linalg.pinv(b_d)
        innovation = project @ (x - predicted)
        if np.max(np.abs(innovation)) > self.max_innovation:
            self.restarts += 1
            self.estimate = np.zeros(N_COORDINATES)
        else:
            gain = 1.0 - math.exp(-duration_s / self.time_constant_s)
            self.estimate = self.estimate + gain * innovation
        return self.estimate

    def predict(self, x: np.ndarray, u: np.ndarray, duration_s: float) -> np.ndarray:
        """State (26,) ``duration_s`` (to the microsecond) after ``x`` with rotor speeds ``u``
        (8,) held, on the MPC's prediction model: the linear model about trim plus the
        current estimate (flight.rt_schedule.Predictor). ZOH by binary powers of the 1 us
        step (within 1e-11 of scipy's expm, ~0.1 ms for a new duration instead of ~10 ms),
        kept per duration."""
        us = round(duration_s * 1e6)
        if us <= 0:
            return np.asarray(x, float)
        a, b = self._zoh_at(us)
        v = np.concatenate([np.asarray(u, float) - self._u_trim, self.estimate])
        return self._x_trim + a @ (np.asarray(x, float) - self._x_trim) + b @ v

    def _zoh_at(self, us: int) -> tuple[np.ndarray, np.ndarray]:
        """(A, [B B_d]) over ``us`` (>= 1) microseconds, kept per duration."""
        zoh = self._zoh.get(us)
        if zoh is None:
            if len(self._zoh) >= PREDICTION_CACHE:
                self._zoh.clear()
            zoh = self._zoh[us] = _zoh_of(self._powers, us, self._A.shape[0])
        return zoh

    def model_disturbance(self) -> np.ndarray:
        """B_d d (26,): the additive per-tick term of the MPC's prediction model."""
        return self.input_matrix @ self.estimate


def _zoh_powers(ac: np.ndarray, bc: np.ndarray) -> list[np.ndarray]:
    """Phi(2^k us), k = 0..ZOH_BITS - 1, of the block [[Ac, Bc], [0, 0]]: the 1 us step by
    its Taylor series (|M h| ~ 2e-5: the fourth-order term is below round-off), then repeated
    squaring. A scipy expm of this block takes ~10 ms; 24 squarings ~0.5 ms."""
    n, m = bc.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = ac, bc
    h = block * 1e-6
    phi = np.eye(n + m) + h @ (np.eye(n + m) + h @ (np.eye(n + m) / 2 + h / 6))
    powers = [phi]
    for _ in range(ZOH_BITS - 1):
        powers.append(powers[-1] @ powers[-1])
    return powers


def _zoh_of(powers: list[np.ndarray], us: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(A (n, n), [B B_d]) over ``us`` (>= 1) microseconds from the binary powers."""
    if us >= 1 << len(powers):
        raise ValueError(f"prediction over {us} us exceeds {1 << len(powers)} us")
    phi = None
    for k, p in enumerate(powers):
        if us >> k & 1:
            phi = p if phi is None else phi @ p
    return phi[:n, :n].copy(), phi[:n, n:].copy()
