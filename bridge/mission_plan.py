"""Client mission items -> timed payload waypoints the fc flies, and the progress through them.

Supported items: MAV_CMD_NAV_WAYPOINT (frames GLOBAL_RELATIVE_ALT[_INT], GLOBAL[_INT] with
altitude AMSL, LOCAL_NED; param1 hold s, param2 acceptance radius m), MAV_CMD_NAV_TAKEOFF
(climb to its altitude over the previous point; NaN/0 lat, lon = there),
MAV_CMD_NAV_RETURN_TO_LAUNCH (back over home at the altitude reached: no landing, the payload
hangs below the quads), MAV_CMD_NAV_LOITER_TIME (param1 s there; NaN/0 lat, lon = the previous
point), MAV_CMD_NAV_LAND (last item only: down to the start height at its point, NaN/0 lat, lon
= the previous point; once reached the fc lands: back to the start pose, disarm),
MAV_CMD_DO_CHANGE_SPEED
(param2 m/s for the following legs) and tandem's MAV_CMD_TANDEM_TIMED_WAYPOINT, which passes
through unchanged (a mission is either all timed waypoints or none). Anything else is refused
as MAV_MISSION_UNSUPPORTED, a point outside the geofence (shrunk by a margin) or below the
payload x bound as MAV_MISSION_INVALID.

Each leg between two points is a cubic with zero end velocities (the fc's Hermite reference
with zero tangents): duration max(d / speed, sqrt(6 d / a_max), min_leg_s), so its peak speed is
1.5 d / T and its peak acceleration 6 d / T^2 <= a_max. World frame z up, m, s. Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bridge.geo import HomeProjection
from common.geofence import Fence
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup
from messages.mission import XY_SCALE, decode_waypoint

GLOBAL_FRAMES = {
    mav.MAV_FRAME_GLOBAL: False,  # value: altitude relative to home (else AMSL)
    mav.MAV_FRAME_GLOBAL_INT: False,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: True,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
}
INT_FRAMES = {mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
LOCAL_FRAMES = {mav.MAV_FRAME_LOCAL_NED}
NAV_COMMANDS = {
    mav.MAV_CMD_NAV_WAYPOINT,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_NAV_LOITER_TIME,
    mav.MAV_CMD_NAV_LAND,
}
HERE_COMMANDS = {mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_LAND}
"""Items whose lat/lon 0/0 mean: over the previous point."""
MISSION_TYPE = mav.MAV_MISSION_TYPE_MISSION
LEG_EPS_M = 1e-3  # a point closer than this to the previous one adds no leg


@dataclass(frozen=True)
class Item:
    """One mission item as the client sent it (MISSION_ITEM_INT fields; x, y are lat/lon 1e7
    in global frames and m * 1e4 in local frames, as MISSION_ITEM_INT defines them)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg) -> Item:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees / metres scaled)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = XY_SCALE if msg.frame in LOCAL_FRAMES else 1e7
            x = round(x * scale) if math.isfinite(x) else 0
            y = round(y * scale) if math.isfinite(y) else 0
        return cls(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            int(x),
            int(y),
            float(msg.z),
        )

    def as_int_message(
        self, target_system: int, target_component: int, mission_type: int = MISSION_TYPE
    ):
        return mav.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x,
            self.y, self.z, mission_type,
        )  # fmt: skip

    def as_float_message(
        self, target_system: int, target_component: int, mission_type: int = MISSION_TYPE
    ):
        scale = XY_SCALE if self.frame in LOCAL_FRAMES else 1e7
        return mav.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x / scale, self.y / scale, self.z, mission_type,
        )  # fmt: skip


class PlanError(ValueError):
    """A mission the vehicle refuses: ``result`` is the MAV_MISSION_RESULT, the text says why."""

    def __init__(self, result: int, text: str):
        super().__init__(text)
        self.result = result


@dataclass(frozen=True)
class PlanLimits:
    """Where and how the payload may fly."""

    fence: Fence  # the simulator's box less reach.toml's margin (common/geofence.py)
    payload_x_min_m: float
    max_speed_m_s: float
    max_accel_m_s2: float
    min_leg_s: float
    acceptance_radius_m: float


@dataclass
class TimedPlan:
    """The waypoints uploaded to the fc and when each client item is due.

    ``times_s`` (n,), ``positions_m`` (n, 3), ``velocities_m_s`` (n, 3) world z up;
    ``item_time_s[seq]`` mission time the reference reaches client item ``seq``,
    ``item_position_m[seq]`` its point (None for items without one), ``radius_m[seq]``."""

    times_s: np.ndarray
    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    item_time_s: dict[int, float] = field(default_factory=dict)
    item_position_m: dict[int, np.ndarray | None] = field(default_factory=dict)
    radius_m: dict[int, float] = field(default_factory=dict)
    timed: bool = False  # tandem timed waypoints, passed through
    land_at_end: bool = False  # the last item is a LAND: the fc lands once it is reached


def item_point(
    item: Item, home: HomeProjection, previous_m: np.ndarray, home_m: np.ndarray
) -> np.ndarray:
    """World z-up point (3,) m of a NAV item; ``home_m`` (3,) the start pose (relative
    altitudes are above it, RTL flies over it, LAND comes down to its height)."""
    if item.command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # over home, at the altitude it has
        return np.array([home_m[0], home_m[1], previous_m[2]], float)
    if item.frame in LOCAL_FRAMES:
        return ned_to_zup([item.x / XY_SCALE, item.y / XY_SCALE, item.z])
    if item.frame not in GLOBAL_FRAMES:
        raise PlanError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame}")
    up = home_m[2] + item.z if GLOBAL_FRAMES[item.frame] else item.z - home.alt0_m
    if item.command == mav.MAV_CMD_NAV_LAND:
        up = home_m[2]  # the payload's start height
    if item.command in HERE_COMMANDS and item.x == 0 and item.y == 0:
        return np.array([previous_m[0], previous_m[1], up])
    north, east = home.to_local(item.x * 1e-7, item.y * 1e-7)
    return ned_to_zup([north, east, -up])


def check_point(point: np.ndarray, seq: int, limits: PlanLimits) -> None:
    if not np.all(np.isfinite(point)):
        raise PlanError(mav.MAV_MISSION_INVALID, f"item {seq}: non-finite position")
    if limits.fence.outside(point)[0]:
        raise PlanError(
            mav.MAV_MISSION_INVALID,
            f"item {seq} outside the geofence: {np.round(point, 2).tolist()} m",
        )
    if point[0] < limits.payload_x_min_m:
        raise PlanError(
            mav.MAV_MISSION_INVALID,
            f"item {seq} below the payload x bound {limits.payload_x_min_m} m: {point[0]:.2f} m",
        )


def validate(
    items: list[Item], home: HomeProjection, limits: PlanLimits, *, home_m: np.ndarray
) -> None:
    """Raise :class:`PlanError` if the vehicle cannot fly ``items`` (from any start point);
    ``home_m`` (3,) the start pose."""
    if not items:
        raise PlanError(mav.MAV_MISSION_INVALID, "empty mission")
    timed = [i.command == mav.MAV_CMD_TANDEM_TIMED_WAYPOINT for i in items]
    if any(timed) and not all(timed):
        raise PlanError(
            mav.MAV_MISSION_UNSUPPORTED, "timed waypoints cannot be mixed with other items"
        )
    if all(timed):
        _timed_plan(items)  # raises on bad times
        return
    previous = np.asarray(home_m, float).copy()
    for item in items:
        if item.command == mav.MAV_CMD_NAV_LAND and item is not items[-1]:
            raise PlanError(mav.MAV_MISSION_INVALID, f"item {item.seq}: LAND must be the last item")
        if item.command in NAV_COMMANDS:
            previous = item_point(item, home, previous, home_m)
            check_point(previous, item.seq, limits)
            if math.isfinite(item.param1) and item.param1 < 0:
                raise PlanError(mav.MAV_MISSION_INVALID_PARAM1, f"item {item.seq}: hold time")
        elif item.command == mav.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(item.param2) and item.param2 > limits.max_speed_m_s:
                raise PlanError(
                    mav.MAV_MISSION_INVALID_PARAM2,
                    f"item {item.seq}: speed {item.param2} m/s above {limits.max_speed_m_s}",
                )
        else:
            raise PlanError(
                mav.MAV_MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} unsupported"
            )
    if not any(i.command in NAV_COMMANDS for i in items):
        raise PlanError(mav.MAV_MISSION_INVALID, "mission has no waypoint")


def leg_time_s(distance_m: float, speed_m_s: float, limits: PlanLimits) -> float:
    return max(
        distance_m / speed_m_s,
        math.sqrt(6.0 * distance_m / limits.max_accel_m_s2),
        limits.min_leg_s,
    )


def build_plan(
    items: list[Item],
    start_m,
    speed_m_s: float,
    home: HomeProjection,
    limits: PlanLimits,
    first_seq: int = 0,
    *,
    home_m: np.ndarray,
) -> TimedPlan:
    """The timed waypoints for ``items[first_seq:]`` flown from ``start_m`` (3,) world z up
    (``home_m`` (3,): the start pose, :func:`item_point`).

    Timed tandem waypoints pass through unchanged (``start_m`` unused)."""
    validate(items, home, limits, home_m=home_m)
    if items[0].command == mav.MAV_CMD_TANDEM_TIMED_WAYPOINT:
        return _timed_plan(items)
    point = np.asarray(start_m, dtype=float).copy()
    t = 0.0
    times, points = [0.0], [point.copy()]
    plan = TimedPlan(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    for item in items:
        if item.command == mav.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(item.param2) and item.param2 > 0:
                speed_m_s = item.param2
            plan.item_time_s[item.seq] = t
            plan.item_position_m[item.seq] = None
            continue
        if item.seq < first_seq:
            continue
        target = item_point(item, home, point, home_m)
        distance = float(np.linalg.norm(target - point))
        if distance >= LEG_EPS_M:
            t += leg_time_s(distance, speed_m_s, limits)
            times.append(t)
            points.append(target)
            point = target
        plan.item_time_s[item.seq] = t
        plan.item_position_m[item.seq] = target
        radius = item.param2 if math.isfinite(item.param2) and item.param2 > 0 else 0.0
        if item.command != mav.MAV_CMD_NAV_WAYPOINT:
            radius = 0.0  # param2 is not an acceptance radius there
        plan.radius_m[item.seq] = radius or limits.acceptance_radius_m
        hold = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
        if hold > 0:
            t += hold
            times.append(t)
            points.append(point.copy())
    if len(times) == 1:  # every point is where the payload is: a short hold there
        times.append(limits.min_leg_s)
        points.append(point.copy())
    plan.times_s = np.array(times)
    plan.positions_m = np.array(points)
    plan.velocities_m_s = np.zeros_like(plan.positions_m)
    plan.land_at_end = items[-1].command == mav.MAV_CMD_NAV_LAND
    return plan


def _timed_plan(items: list[Item]) -> TimedPlan:
    waypoints = []
    for item in items:
        msg = item.as_int_message(0, 0)
        try:
            waypoints.append(decode_waypoint(msg))
        except ValueError as exc:
            raise PlanError(mav.MAV_MISSION_INVALID, str(exc)) from None
    times = np.array([w[0] for w in waypoints])
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise PlanError(mav.MAV_MISSION_INVALID, "timed waypoints need increasing finite times")
    t0 = times[0]
    plan = TimedPlan(
        times,
        np.array([w[1] for w in waypoints]),
        np.array([w[2] for w in waypoints]),
        timed=True,
    )
    for item, (t, p, _v) in zip(items, waypoints, strict=True):
        plan.item_time_s[item.seq] = t - t0
        plan.item_position_m[item.seq] = p
        plan.radius_m[item.seq] = math.inf  # timed: reached at its time
    return plan


class MissionProgress:
    """Which client item is current while the fc flies a plan.

    ``update(t_mission_s, payload_m)`` returns the seqs newly reached: an item is reached
    when the reference has reached it (its time passed) and the payload is within its
    acceptance radius; items are reached in order."""

    def __init__(self, plan: TimedPlan, count: int, first_seq: int = 0):
        self.plan = plan
        self.count = count
        self.current = first_seq
        self.reached: list[int] = []

    @property
    def complete(self) -> bool:
        return self.current >= self.count

    @property
    def current_seq(self) -> int:
        """MISSION_CURRENT.seq: the item being flown to (the last one once complete)."""
        return min(self.current, self.count - 1)

    def update(self, t_mission_s: float, payload_m) -> list[int]:
        newly = []
        while self.current < self.count:
            seq = self.current
            if t_mission_s < self.plan.item_time_s.get(seq, math.inf):
                break
            point = self.plan.item_position_m.get(seq)
            if point is not None:
                gap = float(np.linalg.norm(np.asarray(payload_m, float) - point))
                if gap > self.plan.radius_m.get(seq, 0.0):
                    break
            newly.append(seq)
            self.reached.append(seq)
            self.current += 1
        return newly
