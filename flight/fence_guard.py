"""The fc's uploaded geofence: stored, checked against the simulator's box, enforced on every
target and mission, and watched in flight (PX4's navigator geofence and GF_ACTION). Pure.

The fence arrives as a mission transfer of mission_type FENCE (:mod:`messages.fence`); a new
upload replaces it, an empty one or MISSION_CLEAR_ALL clears it; it lives as long as the fc
process. It is refused (with the reason) when an inclusion zone leaves the box a payload
reference must stay in (``reach``'s fence), when a zone does not allow home (the start pose,
as PX4 checks home), or when the payload in flight is outside it and GF_ACTION is not 0 (as
PX4). Targets and missions must stay inside the box and the fence; in flight the payload is
checked every control tick and GF_ACTION is taken once per breach. World frame z up, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from common.geofence import (
    BREACH_ALTITUDE,
    BREACH_NONE,
    GF_ACTIONS,
    Fence,
    UploadedFence,
    Zone,
)
from common.reach import ReachError, ReachLimits, check_mission
from flight.commander import Commander
from flight.effects import Text, critical, info
from flight.reference import MissionReference
from messages.dialect import mavlink as mav
from messages.fence import decode_zones

MISSION_STEP_S = 0.05  # s, a mission's path is checked as chords this far apart in time
BREACH_TYPES = {
    BREACH_NONE: mav.FENCE_BREACH_NONE,
    BREACH_ALTITUDE: mav.FENCE_BREACH_MAXALT,
}  # every other breach: FENCE_BREACH_BOUNDARY
NONE, WARNING, HOLD, RETURN, TERMINATE, LAND = range(6)


def _fmt(p) -> str:
    return str(np.round(np.asarray(p, float), 2).tolist())


def _refusal(zones: tuple[Zone, ...], point_m: np.ndarray, what: str) -> str:
    """Why ``zones`` refuse world point ``point_m`` (``what`` names it): the first exclusion
    zone holding it, the only inclusion zone, or none of the inclusion zones (one must)."""
    for i, zone in enumerate(zones):
        if not zone.inclusion and zone.contains(point_m[:2]):
            return f"zone {i} does not allow {what}"
    inclusions = [i for i, zone in enumerate(zones) if zone.inclusion]
    if len(inclusions) == 1:
        return f"zone {inclusions[0]} does not allow {what}"
    return f"no inclusion zone holds {what}"


@dataclass(frozen=True)
class Breach:
    """A breach just detected: ``kind`` (common.geofence BREACH_*), where, the action to take."""

    kind: str
    point_m: np.ndarray
    action: int


class FenceGuard:
    """The uploaded fence with its parameters, and the breach state the fc reports."""

    def __init__(
        self, action: int, max_hor_dist_m: float, max_ver_dist_m: float, box: Fence | None
    ):
        self.box = box  # the box a payload reference stays in (None: unchecked)
        self.action = action
        self.fence = UploadedFence(max_hor_dist_m=max_hor_dist_m, max_ver_dist_m=max_ver_dist_m)
        self.home_known = False
        self.items: list = []  # MISSION_ITEM_INT of the fence last accepted (for downloads)
        self.outside = False  # the payload was outside at the last check
        self.breach_count = 0
        self.breach_kind = BREACH_NONE  # of the last breach
        self.breach_time_ms = 0  # sim time of the last breach

    # ---------------------------------------------------------------- configuration
    def set_home(self, home_m) -> None:
        """The start pose (3,) m: GF_MAX_HOR_DIST / GF_MAX_VER_DIST are measured from it."""
        self.fence = self.fence.at_home(home_m)
        self.home_known = True

    def set_params(self, action: float, max_hor_dist_m: float, max_ver_dist_m: float) -> str:
        """GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST; the reason they are refused, or ""."""
        if not all(math.isfinite(v) for v in (action, max_hor_dist_m, max_ver_dist_m)):
            return "geofence parameters must be finite"
        if round(action) not in GF_ACTIONS:
            return f"GF_ACTION {action:g} unknown (0..5)"
        if max_hor_dist_m < 0 or max_ver_dist_m < 0:
            return "GF_MAX_HOR_DIST and GF_MAX_VER_DIST must be >= 0 (0: off)"
        self.action = round(action)
        self.fence = replace(
            self.fence, max_hor_dist_m=float(max_hor_dist_m), max_ver_dist_m=float(max_ver_dist_m)
        )
        return ""

    def replace(self, zones: tuple[Zone, ...], items: list, payload_m, airborne: bool) -> str:
        """Store ``zones`` (uploaded as ``items``; empty: clear); the reason it is refused, or ""."""
        for i, zone in enumerate(zones):
            if zone.inclusion and self.box is not None and not zone.inside_box(self.box):
                lo, hi = _fmt(self.box.min_m[:2]), _fmt(self.box.max_m[:2])
                return f"zone {i} leaves the geofence box x, y {lo} .. {hi} m"
        fence = replace(self.fence, zones=tuple(zones))
        home = np.asarray(self.fence.home_m, float)
        if self.home_known and not fence.zones_allow(home[:2]):
            return _refusal(zones, home, f"home {_fmt(home)} m")
        payload = np.asarray(payload_m, float)
        if airborne and self.action != NONE and not fence.zones_allow(payload[:2]):
            return _refusal(zones, payload, f"the payload at {_fmt(payload)} m")
        self.fence = fence
        self.items = list(items)
        return ""

    # ---------------------------------------------------------------- checks
    def target_error(self, start_m, target_m) -> str:
        """Why a go-to from ``start_m`` to ``target_m`` (3,) m may not be flown, or ""."""
        t = np.asarray(target_m, float)
        if self.box is not None and self.box.outside(t)[0]:
            return "outside the geofence"
        return self.fence.path_error(start_m, [t])

    def mission_error(self, mission) -> str:
        """Why a mission (flight.reference.MissionReference) leaves the fence, or ""; its
        path is checked as straight chords MISSION_STEP_S apart (a chord is < 1 mm from the
        cubic at the reach limits)."""
        if not self.fence.active:
            return ""
        steps = max(1, math.ceil(mission.duration_s / MISSION_STEP_S))
        points, _ = mission.sample(np.linspace(0.0, mission.duration_s, steps + 1))
        if not self.fence.allows(points[0]):
            return f"starts outside the uploaded geofence at {_fmt(points[0])} m"
        return self.fence.path_error(points[0], points[1:])

    def check(self, payload_m, t_s: float, armed: bool) -> Breach | None:
        """The payload (3,) m at sim time ``t_s``, each control tick: a Breach when it has just
        left the fence (armed; counted once until it is back inside), else None."""
        kind = self.fence.breach(payload_m) if self.fence.active else BREACH_NONE
        was, self.outside = self.outside, kind != BREACH_NONE
        if not self.outside or was or not armed:
            return None
        self.breach_count += 1
        self.breach_kind = kind
        self.breach_time_ms = round(t_s * 1e3)
        return Breach(kind, np.asarray(payload_m, float).copy(), self.action)

    def status(self):
        """FENCE_STATUS now (breach_time in sim ms; no velocity limiting: MITIGATE_NONE)."""
        return mav.MAVLink_fence_status_message(
            int(self.outside),
            min(self.breach_count, 65535),
            BREACH_TYPES.get(self.breach_kind, mav.FENCE_BREACH_BOUNDARY),
            self.breach_time_ms % 2**32,
            mav.FENCE_MITIGATE_NONE,
        )


def describe(breach: Breach) -> str:
    """The breach's text, its action first (a UDP client sees the first 50 characters)."""
    what = "altitude" if breach.kind == BREACH_ALTITUDE else "boundary"
    return (
        f"geofence breach: {GF_ACTIONS[breach.action]} (GF_ACTION {breach.action}), "
        f"{what} at {_fmt(breach.point_m)} m"
    )


def take_action(
    breach: Breach, commander: Commander, home_m, payload_m, t_s: float
) -> tuple[str, bool]:
    """GF_ACTION of ``breach`` on ``commander`` at sim time ``t_s``: (the breach's text, whether
    the motors go off). 0 none and 1 warning change nothing; 2 hold where the payload is; 3
    return and 5 land: the fc's LAND (back to ``home_m``, the start pose, then disarm); 4
    terminate: disarmed in flight, motors off (PX4's flight termination)."""
    text = describe(breach)
    if breach.action == HOLD:
        commander.hold(payload_m, t_s)
    elif breach.action == TERMINATE:
        commander.disarm(force=True, airborne=True)
        return text, True
    elif breach.action in (RETURN, LAND):
        verdict = commander.land(home_m, payload_m, t_s)
        if not verdict.accepted:
            text += f" ({verdict.text})"
    return text, False


@dataclass(frozen=True)
class FenceTick:
    """One control tick's check: ``changed`` (the payload left or re-entered the fence:
    FENCE_STATUS at once), the breach's ``text`` (None: no breach), ``motors_off`` (GF_ACTION
    4 cut them)."""

    changed: bool
    text: Text | None = None
    motors_off: bool = False


def watch(guard: FenceGuard, commander: Commander, home_m, payload_m, t_s: float) -> FenceTick:
    """The payload (3,) m against the uploaded fence at sim time ``t_s``: on a breach,
    GF_ACTION on ``commander`` (not during a landing: the fc's last action, which a breach
    must not undo)."""
    was_outside = guard.outside
    breach = guard.check(payload_m, t_s, commander.armed and not commander.landing)
    changed = guard.outside != was_outside
    if breach is None:
        return FenceTick(changed)
    text, motors_off = take_action(breach, commander, home_m, payload_m, t_s)
    say = info if breach.action == NONE else critical
    return FenceTick(changed, say(f"fc: {text}"), motors_off)


def upload(guard: FenceGuard, items: list, payload_m, airborne: bool) -> Text:
    """A complete fence upload of MISSION_ITEM_INT ``items`` (empty: cleared) stored in
    ``guard``; the text saying so. Raises ValueError (FenceItemError: malformed) with the
    reason it is refused (then MAV_MISSION_DENIED)."""
    zones = decode_zones(items)
    error = guard.replace(zones, items, payload_m, airborne)
    if error:
        raise ValueError(error)
    text = f"{len(zones)} zone(s) with the box" if zones else "cleared: the box only"
    return info(f"fc: geofence {text}")


def mission_refusal(
    mission: MissionReference, reach: tuple[ReachLimits, Fence] | None, guard: FenceGuard
) -> str:
    """Why an uploaded mission may not be flown (the reach limits and the box of
    common.reach, then the uploaded fence), or ""."""
    if reach is not None:
        try:
            check_mission(
                mission.times_s,
                mission.positions_m,
                mission.velocities_m_s,
                *reach,
                check_accel=False,  # (corners of a sampled CSV; the ground checks its legs)
            )
        except ReachError as exc:
            return str(exc)
    return guard.mission_error(mission)
