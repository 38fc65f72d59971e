"""Seeded disturbances: constant wind, Gauss-Markov gusts (truth) and published-state noise.

Gusts: each of the 9 world force components (quad 1, quad 2, payload) follows
g[n+1] = a g[n] + s sqrt(1 - a^2) xi[n], a = exp(-h / tau), xi ~ N(0, 1), starting at 0,
held over each physics step. Drawn per step from one stream, so the sequence does not
depend on how the run is split into advance() calls. Noise: independent Gaussian errors
on a copy of the published state; the truth is never perturbed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim import layout as L


class Gusts:
    """World forces (n, NE) per physics step: wind plus gusts; (1, NE) when gusts are off."""

    def __init__(self, disturbances, step_s: float):
        self._cfg = disturbances
        self._wind = np.concatenate(
            [disturbances.wind_force_quad_n] * 2 + [disturbances.wind_force_payload_n]
        ).astype(float)
        self._a = float(np.exp(-step_s / disturbances.gust_time_constant_s))
        self._b = disturbances.gust_force_std_n * float(np.sqrt(1.0 - self._a**2))
        self.reset()

    @property
    def enabled(self) -> bool:
        return self._cfg.gust_force_std_n > 0.0

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._cfg.gust_seed)
        self._gust = np.zeros(L.NE)

    def forces(self, n_steps: int) -> np.ndarray:
        """Forces (n_steps, NE) N for the next n_steps steps, or the constant (1, NE)."""
        if not self.enabled or n_steps == 0:
            return (self._wind + self._gust)[None, :]
        # The first-order filter g[n] = b xi[n] + a g[n-1], step by step: bit for bit what
        # scipy.signal.lfilter([b], [1, -a], xi, zi=a g[-1]) gave, without importing
        # scipy.signal (1-5 s) at the first gust step, inside the running loop, where it
        # stalled the simulator's heartbeat past the ground's node-lost limit (issue 26).
        xi = self._rng.standard_normal((n_steps, L.NE))
        gust = np.empty_like(xi)
        g = self._gust
        for n in range(n_steps):
            g = self._b * xi[n] + self._a * g
            gust[n] = g
        self._gust = gust[-1].copy()
        return gust + self._wind

    def current(self) -> np.ndarray:
        """The force (NE,) N held over the last step."""
        return self._wind + self._gust


class StateNoise:
    """Seeded Gaussian noise on published snapshots (a PlantState-like frozen dataclass)."""

    def __init__(self, disturbances):
        self._cfg = disturbances
        self.reset()

    @property
    def enabled(self) -> bool:
        c = self._cfg
        return (
            c.position_noise_std_m > 0.0
            or c.velocity_noise_std_m_s > 0.0
            or c.attitude_noise_std_rad > 0.0
            or c.body_rate_noise_std_rad_s > 0.0
        )

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._cfg.noise_seed)

    def perturb(self, state):
        """A noisy copy of ``state``; attitude noise is a body-frame rotation vector."""
        c, rng = self._cfg, self._rng
        rotation = rng.normal(0.0, 1.0, (2, 3)) * c.attitude_noise_std_rad
        return dataclasses.replace(
            state,
            quad_pos=state.quad_pos + rng.normal(0.0, 1.0, (2, 3)) * c.position_noise_std_m,
            quad_vel=state.quad_vel + rng.normal(0.0, 1.0, (2, 3)) * c.velocity_noise_std_m_s,
            quad_q=np.stack([_rotate(state.quad_q[k], rotation[k]) for k in range(2)]),
            quad_rates=state.quad_rates
            + rng.normal(0.0, 1.0, (2, 3)) * c.body_rate_noise_std_rad_s,
            payload_pos=state.payload_pos + rng.normal(0.0, 1.0, 3) * c.position_noise_std_m,
            payload_vel=state.payload_vel + rng.normal(0.0, 1.0, 3) * c.velocity_noise_std_m_s,
        )


def _rotate(q: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """q (x) exp(rotation_vector / 2), both wxyz; rotation in the body frame, rad."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle == 0.0:
        return q.copy()
    dw = np.cos(angle / 2)
    dv = np.sin(angle / 2) * rotation_vector / angle
    w, v = q[0], q[1:]
    out = np.concatenate([[w * dw - v @ dv], w * dv + dw * v + np.cross(v, dv)])
    return out / np.linalg.norm(out)
