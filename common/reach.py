"""What a payload reference may ask of the vehicle, checked before anything moves.

tandem-gcs checks every go-to target, mission and CSV before sending it, and tandem-fc checks
again before accepting it: positions inside the simulator's geofence (shrunk by a margin for
the quads above the payload), speed and acceleration within what the stack tracks, and a
start near the payload. A mission is what the fc flies: cubic Hermite segments through timed
waypoints (flight/reference.py MissionReference), so its acceleration is linear in time on
each segment and its extremes are at the segment ends; its speed is checked at the ends and
at interior points. World frame z up, metres, seconds. Pure (numpy only).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from common.config import ConfigError, config_path, load_config, param
from common.geofence import Fence, load_box

HERMITE_SPEED_SAMPLES = np.linspace(0.0, 1.0, 9)  # where a segment's speed is evaluated


class ReachError(ValueError):
    """A reference the vehicle cannot or must not fly; the message says which point and why."""


@dataclass(frozen=True)
class ReachLimits:
    """``config/reach.toml``."""

    speed_max_m_s: float = param(units="m/s", gt=0, doc="highest payload reference speed")
    accel_max_m_s2: float = param(units="m/s^2", gt=0, doc="highest payload reference accel.")
    step_max_m: float = param(units="m", gt=0, doc="farthest start of a mission from the payload")
    geofence_margin_m: float = param(units="m", ge=0, doc="reference keeps this inside the fence")


def load_reach(config_dir: str | os.PathLike[str] | None = None) -> tuple[ReachLimits, Fence]:
    """Limits from ``reach.toml`` and the fence: the box of ``sim.toml`` [divergence]
    (:mod:`common.geofence`) less ``geofence_margin_m``."""
    limits = load_config(config_path(config_dir, "reach.toml"), ReachLimits)
    box = load_box(config_dir)
    m = limits.geofence_margin_m
    try:
        return limits, box.shrunk(m)
    except ValueError:
        sim_path = config_path(config_dir, "sim.toml")
        raise ConfigError(
            f"{sim_path}: the geofence less reach.toml geofence_margin_m = {m} m leaves no room"
        ) from None


def _fmt(p: ArrayLike) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in np.asarray(p, float)) + ") m"


def check_point(point: ArrayLike, fence: Fence, what: str = "target") -> None:
    """A go-to target or line end (3,) m inside the fence."""
    if fence.outside(point)[0]:
        raise ReachError(
            f"{what} {_fmt(point)} is outside the geofence {_fmt(fence.min_m)} .. {_fmt(fence.max_m)}"
        )


def check_waypoints_in_fence(times_s: ArrayLike, points_m: ArrayLike, fence: Fence) -> None:
    """Waypoints (n,), (n, 3) inside the fence; the error names the first one outside."""
    t = np.asarray(times_s, float)
    p = np.asarray(points_m, float).reshape(-1, 3)
    out = fence.outside(p)
    if out.any():
        i = int(np.argmax(out))
        raise ReachError(
            f"waypoint {i} (t = {t[i]:.4g} s) {_fmt(p[i])} is outside the geofence "
            f"{_fmt(fence.min_m)} .. {_fmt(fence.max_m)}"
        )


def hermite_extremes(
    times_s: ArrayLike, positions_m: ArrayLike, velocities_m_s: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Per segment (n-1,): the largest speed (m/s, at 9 points) and acceleration (m/s^2, exact)."""
    t = np.asarray(times_s, float)
    p = np.asarray(positions_m, float).reshape(-1, 3)
    v = np.asarray(velocities_m_s, float).reshape(-1, 3)
    h = np.diff(t)[:, None]
    dp, v0, v1 = p[1:] - p[:-1], v[:-1], v[1:]
    a0 = (6 * dp - h * (4 * v0 + 2 * v1)) / h**2
    a1 = (-6 * dp + h * (2 * v0 + 4 * v1)) / h**2
    accel = np.maximum(np.linalg.norm(a0, axis=1), np.linalg.norm(a1, axis=1))
    s = HERMITE_SPEED_SAMPLES[None, :, None]
    d00, d10 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1
    d01, d11 = -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    h3 = h[:, None]
    vel = (d00 * p[:-1, None] + d01 * p[1:, None]) / h3 + d10 * v0[:, None] + d11 * v1[:, None]
    speed = np.linalg.norm(vel, axis=2).max(axis=1)
    return speed, accel


def hermite_points(
    times_s: ArrayLike, positions_m: ArrayLike, velocities_m_s: ArrayLike
) -> np.ndarray:
    """(n-1, 9, 3) positions inside each segment (what the fc will ask the payload to visit)."""
    t = np.asarray(times_s, float)
    p = np.asarray(positions_m, float).reshape(-1, 3)
    v = np.asarray(velocities_m_s, float).reshape(-1, 3)
    h = np.diff(t)[:, None, None]
    s = HERMITE_SPEED_SAMPLES[None, :, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p[:-1, None] + h10 * h * v[:-1, None] + h01 * p[1:, None] + h11 * h * v[1:, None]


def check_mission(
    times_s: ArrayLike,
    positions_m: ArrayLike,
    velocities_m_s: ArrayLike,
    limits: ReachLimits,
    fence: Fence,
    start_m: ArrayLike | None = None,
    check_accel: bool = True,
) -> None:
    """Timed waypoints (n,), (n, 3), (n, 3) the fc would fly; ``start_m`` (3,) the payload now.

    ``check_accel`` False: positions and speeds only (a sampled path with corners, whose
    acceleration :func:`check_legs` judged on its own waypoints). Raises ReachError naming
    the first waypoint (index and time) that breaks a limit.
    """
    t = np.asarray(times_s, float)
    p = np.asarray(positions_m, float).reshape(-1, 3)
    v = np.asarray(velocities_m_s, float).reshape(-1, 3)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ReachError("waypoints must be finite numbers")
    check_waypoints_in_fence(t, p, fence)
    if start_m is not None:
        step = float(np.linalg.norm(p[0] - np.asarray(start_m, float)))
        if not step <= limits.step_max_m:
            raise ReachError(
                f"the mission starts {step:.3g} m from the payload at {_fmt(start_m)}: at most "
                f"{limits.step_max_m:g} m (reach.toml step_max_m); blend it in or fly there first"
            )
    if len(t) < 2:
        return
    between = fence.outside(hermite_points(t, p, v).reshape(-1, 3)).reshape(len(t) - 1, -1)
    if between.any():
        i = int(np.argmax(between.any(axis=1)))
        raise ReachError(
            f"between waypoints {i} and {i + 1} (t = {t[i]:.4g} .. {t[i + 1]:.4g} s) the path "
            f"leaves the geofence {_fmt(fence.min_m)} .. {_fmt(fence.max_m)}"
        )
    speed, accel = hermite_extremes(t, p, v)
    checks = [(speed, limits.speed_max_m_s, "speed", "m/s", "speed_max_m_s")]
    if check_accel:
        checks.append((accel, limits.accel_max_m_s2, "acceleration", "m/s^2", "accel_max_m_s2"))
    for values, limit, name, unit, key in checks:
        over = values > limit
        if over.any():
            i = int(np.argmax(over))
            raise ReachError(
                f"between waypoints {i} and {i + 1} (t = {t[i]:.4g} .. {t[i + 1]:.4g} s) the "
                f"reference needs a {name} of {values[i]:.3g} {unit}: the vehicle tracks at most "
                f"{limit:g} {unit} (reach.toml {key})"
            )


def check_legs(times_s: ArrayLike, points_m: ArrayLike, limits: ReachLimits) -> None:
    """Timed waypoints (n,), (n, 3) flown leg by leg at constant speed (a CSV): each leg's speed,
    and the acceleration of each change of leg velocity (from and to rest at the ends) spread
    over the half legs either side of its waypoint."""
    t = np.asarray(times_s, float)
    p = np.asarray(points_m, float).reshape(-1, 3)
    dt = np.diff(t)
    v = np.diff(p, axis=0) / dt[:, None]
    speed = np.linalg.norm(v, axis=1)
    if (speed > limits.speed_max_m_s).any():
        i = int(np.argmax(speed > limits.speed_max_m_s))
        raise ReachError(
            f"waypoints {i} -> {i + 1} (t = {t[i]:.4g} .. {t[i + 1]:.4g} s) ask for "
            f"{speed[i]:.3g} m/s: the vehicle tracks at most {limits.speed_max_m_s:g} m/s "
            "(reach.toml speed_max_m_s)"
        )
    rest = np.zeros((1, 3))
    dv = np.diff(np.concatenate([rest, v, rest]), axis=0)  # (n, 3): change at each waypoint
    half = np.concatenate([[0.0], dt, [0.0]])
    window = (half[:-1] + half[1:]) / 2  # (n,)
    accel = np.linalg.norm(dv, axis=1) / window
    if (accel > limits.accel_max_m_s2).any():
        i = int(np.argmax(accel > limits.accel_max_m_s2))
        raise ReachError(
            f"at waypoint {i} (t = {t[i]:.4g} s) the velocity changes by "
            f"{np.linalg.norm(dv[i]):.3g} m/s within {window[i]:.3g} s: {accel[i]:.3g} m/s^2, "
            f"the vehicle tracks at most {limits.accel_max_m_s2:g} m/s^2 (reach.toml accel_max_m_s2)"
        )
