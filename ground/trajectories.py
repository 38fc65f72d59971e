"""Payload reference trajectories (docs/architecture.md, Conventions), world frame z up,
metres and seconds.

Every trajectory has ``duration_s`` and ``sample(t_s) -> (position (..., 3), velocity (..., 3))``
for a scalar or an array of times since its start; times outside [0, duration] are
clamped (the trajectory holds its end point with zero velocity after the end).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Trajectory(Protocol):
    """What every trajectory here provides (and what :class:`Blended` blends in)."""

    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]: ...


def _clamp(t_s, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    inside = (t >= 0.0) & (t <= duration_s)
    return np.clip(t, 0.0, duration_s), inside


@dataclass(frozen=True)
class Spiral:
    """x = cx + r cos(2πt/T), y = cy + r sin(2πt/T), z = cz + c t (the paper's spiral, typo fixed)."""

    radius_m: float = 1.0
    period_s: float = 20.0
    climb_m_s: float = 0.1
    duration_s: float = 30.0
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def sample(self, t_s):
        t, inside = _clamp(t_s, self.duration_s)
        w = 2.0 * np.pi / self.period_s
        c = np.asarray(self.center_m)
        pos = np.stack(
            [self.radius_m * np.cos(w * t), self.radius_m * np.sin(w * t), self.climb_m_s * t],
            axis=-1,
        )
        vel = np.stack(
            [
                -self.radius_m * w * np.sin(w * t),
                self.radius_m * w * np.cos(w * t),
                np.full_like(t, self.climb_m_s),
            ],
            axis=-1,
        )
        return pos + c, vel * inside[..., None]


@dataclass(frozen=True)
class Figure8:
    """x = cx + a sin(2πt/T), y = cy + (a/2) sin(4πt/T), z = cz."""

    size_m: float = 1.0
    period_s: float = 20.0
    duration_s: float = 30.0
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def sample(self, t_s):
        t, inside = _clamp(t_s, self.duration_s)
        w = 2.0 * np.pi / self.period_s
        a = self.size_m
        pos = np.stack([a * np.sin(w * t), 0.5 * a * np.sin(2 * w * t), np.zeros_like(t)], axis=-1)
        vel = np.stack(
            [a * w * np.cos(w * t), a * w * np.cos(2 * w * t), np.zeros_like(t)], axis=-1
        )
        return pos + np.asarray(self.center_m), vel * inside[..., None]


@dataclass(frozen=True)
class Line:
    """Straight line from ``start_m`` to ``end_m`` at constant ``speed_m_s``."""

    start_m: tuple[float, float, float]
    end_m: tuple[float, float, float]
    speed_m_s: float = 0.2

    @property
    def duration_s(self) -> float:
        length = float(np.linalg.norm(np.subtract(self.end_m, self.start_m)))
        return max(length / self.speed_m_s, 1e-9)

    def sample(self, t_s):
        t, inside = _clamp(t_s, self.duration_s)
        start, end = np.asarray(self.start_m), np.asarray(self.end_m)
        direction = (end - start) / self.duration_s
        pos = start + t[..., None] * direction
        return pos, np.broadcast_to(direction, pos.shape) * inside[..., None]


@dataclass(frozen=True)
class Waypoints:
    """Piecewise-linear path through timed waypoints: ``times_s`` (n,), ``positions_m`` (n, 3).

    Times start at 0 and increase strictly (the CSV loader checks this).
    """

    times_s: tuple[float, ...]
    positions_m: tuple[tuple[float, float, float], ...]

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def sample(self, t_s):
        t, inside = _clamp(t_s, self.duration_s)
        times = np.asarray(self.times_s)
        pts = np.asarray(self.positions_m)
        pos = np.stack([np.interp(t, times, pts[:, k]) for k in range(3)], axis=-1)
        seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        slope = (pts[1:] - pts[:-1]) / np.diff(times)[:, None]
        return pos, slope[seg] * inside[..., None]


@dataclass(frozen=True)
class Hold:
    """Stay at ``position_m`` for ``duration_s``."""

    position_m: tuple[float, float, float]
    duration_s: float = 0.0

    def sample(self, t_s):
        t = np.asarray(t_s, dtype=float)
        pos = np.broadcast_to(np.asarray(self.position_m, float), (*t.shape, 3)).copy()
        return pos, np.zeros_like(pos)


@dataclass(frozen=True)
class Blended:
    """``trajectory`` with a quintic blend-in from ``start_m`` over the first ``blend_s`` seconds.

    p(t) = p_traj(t) + (1 - s(t / blend_s)) (start - p_traj(0)), s the quintic smoothstep
    (s, s', s'' = 0 at 0 and 1 at the end), so the reference starts exactly at ``start_m``
    with the trajectory's own initial velocity and joins it with continuous acceleration.
    """

    trajectory: Trajectory
    start_m: tuple[float, float, float]
    blend_s: float = 5.0

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    def sample(self, t_s):
        pos, vel = self.trajectory.sample(t_s)
        p0, _ = self.trajectory.sample(0.0)
        offset = np.asarray(self.start_m, float) - p0
        tau = np.clip(np.asarray(t_s, float) / self.blend_s, 0.0, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.blend_s
        return pos + (1 - s)[..., None] * offset, vel - ds[..., None] * offset


def clip_to_bounds(positions_m, x_min_m: float = -0.5) -> np.ndarray:
    """A copy of ``positions_m`` (..., 3) with x clipped to the state bound x_P >= x_min_m."""
    clipped = np.array(positions_m, dtype=float, copy=True)
    clipped[..., 0] = np.maximum(clipped[..., 0], x_min_m)
    return clipped
