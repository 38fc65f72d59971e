"""Payload references the flight controller flies: uploaded missions, hold, go-to.

All world frame z up, metres, seconds. ``sample(t_s) -> (position (3,), velocity (3,))``
with ``t_s`` the time since the reference became active; past the end, every reference
holds its last point at zero velocity. ``t_s`` may also be an array of times (K,): then
``(position (K, 3), velocity (K, 3))``, row k equal (bit for bit) to ``sample(t_s[k])``;
the MPC's horizon is one such call per tick (flight/horizon.py).
"""

from __future__ import annotations

import numpy as np


class MissionReference:
    """Cubic Hermite interpolation of timed waypoints with velocities (an uploaded mission).

    ``times_s`` (n,) strictly increasing from 0, ``positions_m`` (n, 3), ``velocities_m_s`` (n, 3).
    Exact at the waypoints in position and velocity, C1 between them.
    """

    def __init__(self, times_s, positions_m, velocities_m_s):
        self.times_s = np.asarray(times_s, dtype=float)
        self.positions_m = np.asarray(positions_m, dtype=float).reshape(-1, 3)
        self.velocities_m_s = np.asarray(velocities_m_s, dtype=float).reshape(-1, 3)
        n = len(self.times_s)
        if n < 1 or self.positions_m.shape[0] != n or self.velocities_m_s.shape[0] != n:
            raise ValueError("a mission needs n >= 1 waypoints with a position and velocity each")
        if not np.all(np.isfinite(self.times_s)):
            raise ValueError("waypoint times must be finite")
        if n > 1 and np.any(np.diff(self.times_s) <= 0):
            raise ValueError("waypoint times must increase strictly")
        if not (np.all(np.isfinite(self.positions_m)) and np.all(np.isfinite(self.velocities_m_s))):
            raise ValueError("waypoints must be finite")

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        if np.ndim(t_s) == 0:
            return self._sample_one(float(t_s) + self.times_s[0])
        t = np.asarray(t_s, dtype=float).reshape(-1) + self.times_s[0]
        if (
            len(self.times_s) > 1
            and t.size
            and self.times_s[0] < t.min() <= t.max() < self.times_s[-1]
        ):
            return self._hermite(t)  # all inside the mission (most ticks): no masks
        pos = np.empty((t.size, 3))
        vel = np.empty((t.size, 3))
        last = (t >= self.times_s[-1]) | (len(self.times_s) == 1)  # hold the last point
        first = ~last & (t <= self.times_s[0])
        inside = ~(last | first)
        pos[last], vel[last] = self.positions_m[-1], 0.0
        pos[first], vel[first] = self.positions_m[0], self.velocities_m_s[0]
        if inside.any():
            pos[inside], vel[inside] = self._hermite(t[inside])
        return pos, vel

    def _hermite(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position (K, 3), velocity (K, 3)) at times ``t`` (K,) on the waypoints' clock,
        each strictly inside the mission."""
        i = np.searchsorted(self.times_s, t, side="right") - 1
        h = (self.times_s[i + 1] - self.times_s[i])[:, None]
        s = (t[:, None] - self.times_s[i][:, None]) / h
        p0, p1 = self.positions_m[i], self.positions_m[i + 1]
        m0, m1 = self.velocities_m_s[i] * h, self.velocities_m_s[i + 1] * h
        return _hermite_blend(s, h, p0, p1, m0, m1)

    def _sample_one(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``sample`` at one time ``t`` on the waypoints' clock: the same arithmetic as the
        array path (bit for bit), without its masks (a scalar call is ~5x cheaper)."""
        if len(self.times_s) == 1 or t >= self.times_s[-1]:
            return self.positions_m[-1].copy(), np.zeros(3)
        if t <= self.times_s[0]:
            return self.positions_m[0].copy(), self.velocities_m_s[0].copy()
        i = int(np.searchsorted(self.times_s, t, side="right")) - 1
        h = self.times_s[i + 1] - self.times_s[i]
        s = (t - self.times_s[i]) / h
        p0, p1 = self.positions_m[i], self.positions_m[i + 1]
        m0, m1 = self.velocities_m_s[i] * h, self.velocities_m_s[i + 1] * h
        return _hermite_blend(s, h, p0, p1, m0, m1)


def _hermite_blend(s, h, p0, p1, m0, m1):
    """Cubic Hermite (position, velocity) at fraction ``s`` of a segment of duration ``h`` s
    from ``p0`` to ``p1`` with tangents ``m0``, ``m1`` (velocity x h): scalars or broadcasting
    arrays, the same arithmetic either way."""
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    pos = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
    vel = (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h
    return pos, vel


class HoldReference:
    """Stay at ``position_m`` (3,)."""

    duration_s = 0.0

    def __init__(self, position_m):
        self.position_m = np.asarray(position_m, dtype=float).copy()

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        shape = np.shape(t_s) + (3,)
        return np.broadcast_to(self.position_m, shape).copy(), np.zeros(shape)


class GotoReference:
    """A quintic rest-to-rest move from ``start_m`` to ``target_m`` at ``mean_speed_m_s``, then hold."""

    def __init__(self, start_m, target_m, mean_speed_m_s: float, min_duration_s: float = 2.0):
        self.start_m = np.asarray(start_m, dtype=float).copy()
        self.target_m = np.asarray(target_m, dtype=float).copy()
        distance = float(np.linalg.norm(self.target_m - self.start_m))
        self.duration_s = max(distance / mean_speed_m_s, min_duration_s)

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        tau = np.clip(np.asarray(t_s, dtype=float) / self.duration_s, 0.0, 1.0)[..., None]
        tau2 = tau * tau
        s = tau2 * tau * (10 - 15 * tau + 6 * tau2)
        ds = 30 * tau2 * (1 - tau) * (1 - tau) / self.duration_s
        delta = self.target_m - self.start_m
        return self.start_m + s * delta, ds * delta


class Shifted:
    """The reference source ``t -> ref.sample(t - start_s)`` (absolute sim time in, the
    reference's own clock inside); takes arrays of times, which flight/horizon.py uses to
    sample the whole horizon in one call."""

    takes_arrays = True

    def __init__(self, ref, start_s: float):
        self.ref = ref
        self.start_s = float(start_s)

    def __call__(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        return self.ref.sample(np.asarray(t_s, dtype=float) - self.start_s)
