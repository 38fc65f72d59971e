"""tandem-gcs input checks, before anything is sent: numbers the wire can carry, missions the
wire can hold, and the vehicle's reach (:mod:`common.reach`). Pure (numpy only).

Every failure is a :class:`CheckError` (a usage error, exit 2) naming the argument or the
waypoint. The fc checks missions and targets again on arrival (same :mod:`common.reach`).
"""

from __future__ import annotations

import math

import numpy as np

from common.reach import (
    Fence,
    ReachError,
    ReachLimits,
    check_legs,
    check_mission,
    check_point,
    check_waypoints_in_fence,
)

FLOAT32_MAX = float(np.finfo(np.float32).max)  # SET_POSITION_TARGET / mission params are float32
MISSION_ITEMS_MAX = 65535  # MISSION_COUNT.count is a uint16
# A mission's end this close after its last sample replaces that sample: the times travel as
# float32 (MISSION_ITEM_INT param1), one ulp <= 0.5 ms up to the longest mission (6553 s), and
# an end 1e-8 s after the last sample arrived as the same time (the fc: "waypoint times must
# increase strictly", MISSION INVALID).
END_MERGE_S = 1e-3


class CheckError(ValueError):
    """Input the vehicle must not be sent; the message names the argument or waypoint."""


def check_wire_numbers(named: dict[str, float]) -> None:
    """Each value (keyed by how the user wrote it, e.g. ``--duration`` or ``X``) is a finite
    number a float32 field carries."""
    for name, value in named.items():
        if value is None:
            continue
        v = float(value)
        if not math.isfinite(v):
            raise CheckError(f"{name} must be a finite number, got {value}")
        if abs(v) > FLOAT32_MAX:
            raise CheckError(f"{name} = {value:g} does not fit the wire (float32, |x| <= 3.4e38)")


def mission_times(duration_s: float, spacing_s: float, name: str = "--duration") -> np.ndarray:
    """Waypoint times 0, spacing, ..., duration (the end included; one closer than
    :data:`END_MERGE_S` to the last sample replaces it) once the count fits a mission."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise CheckError(f"{name} must be a positive number, got {duration_s}")
    count = math.floor(duration_s / spacing_s + 1e-9) + 2
    if count > MISSION_ITEMS_MAX:
        longest = (MISSION_ITEMS_MAX - 2) * spacing_s
        raise CheckError(
            f"{name} {duration_s:g} s needs {count} waypoints at {spacing_s:g} s; a MAVLink "
            f"mission holds at most {MISSION_ITEMS_MAX} ({name} <= {longest:g} s)"
        )
    times = np.arange(0.0, duration_s + 1e-9, spacing_s)
    if times[-1] < duration_s - END_MERGE_S:
        times = np.append(times, duration_s)
    elif times[-1] < duration_s - 1e-9:  # (a line from a payload a few um off its pose)
        times[-1] = duration_s
    return times


def mission_waypoints(traj, spacing_s: float, limits: ReachLimits, fence: Fence, start_m=None):
    """(times (n,), positions (n, 3), velocities (n, 3)) of ``traj`` at ``spacing_s``, checked:
    the mission fits the wire and the vehicle can fly it from ``start_m`` (the payload now)."""
    end = getattr(traj, "end_m", None)
    if end is not None:  # a line: refuse a far end before sampling thousands of points
        check_target(end, fence, "the line's end")
    inner = getattr(traj, "trajectory", traj)  # a Blended wraps the trajectory it blends into
    legs = getattr(inner, "positions_m", None)  # timed waypoints flown leg by leg (a CSV)
    try:
        if legs is not None:
            check_waypoints_in_fence(inner.times_s, legs, fence)
            check_legs(inner.times_s, legs, limits)
            if inner is not traj:
                check_blend(traj, limits)
        times = mission_times(traj.duration_s, spacing_s)
        pos, vel = traj.sample(times)
        check_mission(times, pos, vel, limits, fence, start_m, check_accel=legs is None)
    except ReachError as exc:
        raise CheckError(str(exc)) from None
    return times, pos, vel


def check_target(point, fence: Fence, what: str = "the go-to target") -> None:
    """A go-to target / line end (3,) m: float32-representable and inside the fence."""
    check_wire_numbers(dict(zip(("X", "Y", "Z"), point, strict=True)))
    try:
        check_point(point, fence, what)
    except ReachError as exc:
        raise CheckError(str(exc)) from None


QUINTIC_PEAK_SPEED = 1.875  # x distance / time: peak of the rest-to-rest quintic's speed
QUINTIC_PEAK_ACCEL = 10 / math.sqrt(3)  # x distance / time^2: its peak acceleration (5.77)


def check_blend(traj, limits: ReachLimits) -> None:
    """The quintic blend of a Blended ``traj`` (start_m, blend_s, its trajectory's start)."""
    start = np.asarray(traj.trajectory.sample(0.0)[0], float)
    d = float(np.linalg.norm(np.asarray(traj.start_m, float) - start))
    speed = QUINTIC_PEAK_SPEED * d / traj.blend_s
    accel = QUINTIC_PEAK_ACCEL * d / traj.blend_s**2
    if speed > limits.speed_max_m_s or accel > limits.accel_max_m_s2:
        raise ReachError(
            f"blending {d:.3g} m in over {traj.blend_s:g} s needs {speed:.3g} m/s and "
            f"{accel:.3g} m/s^2: at most {limits.speed_max_m_s:g} m/s, {limits.accel_max_m_s2:g} "
            "m/s^2 (reach.toml); use a longer --blend or fly there first"
        )
