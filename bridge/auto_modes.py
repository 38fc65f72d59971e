"""AUTO.TAKEOFF and AUTO.RTL as PX4 flies them, as go-tos the fc flies. Pure.

Takeoff: straight up to its altitude above home (MIS_TAKEOFF_ALT unless the command gives
one), then AUTO.LOITER there, as PX4. Return: climb to RTL_RETURN_ALT above home where the
vehicle is lower, fly over home at that height, then the fc's land (back to the start pose,
disarm), which from over home is PX4's descent. Each step is one fc GOTO; the next one starts
when the fc ended the last (its GOTO turns HOLD) with the payload within ``reach_m`` of its
target. Home is the start pose (the payload of the parked state, as the fc's: its land
ends there). World frame z up, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bridge.px4 import RTL, TAKEOFF, Px4Mode

STEP_EPS_M = 1e-3  # a target this close to the previous point adds no step


@dataclass
class AutoSequence:
    """The go-to targets of one AUTO mode, the one being flown, and whether the fc lands at
    the end (reported as ``mode`` throughout)."""

    mode: Px4Mode
    targets: list[np.ndarray]
    land_at_end: bool
    step: int = 0

    @property
    def target(self) -> np.ndarray | None:
        return self.targets[self.step] if self.step < len(self.targets) else None

    def reached(self, payload_m, reach_m: float) -> bool:
        """Whether the payload is at the current target (True once past the last)."""
        target = self.target
        return target is None or float(np.linalg.norm(np.asarray(payload_m) - target)) <= reach_m


def _steps(start_m, points) -> list[np.ndarray]:
    out, last = [], np.asarray(start_m, float)
    for p in points:
        p = np.asarray(p, float)
        if float(np.linalg.norm(p - last)) >= STEP_EPS_M:
            out.append(p)
            last = p
    return out


def takeoff(payload_m, altitude_m: float, home_m) -> AutoSequence:
    """Up to ``altitude_m`` above home ``home_m`` (3,) over where the payload is."""
    here = np.asarray(payload_m, float)
    up = float(home_m[2]) + altitude_m
    return AutoSequence(TAKEOFF, _steps(here, [[here[0], here[1], up]]), False)


def return_to_launch(payload_m, return_alt_m: float, home_m) -> AutoSequence:
    """Climb to ``return_alt_m`` above home ``home_m`` (3,) (if lower), over home at that
    height, then land."""
    here = np.asarray(payload_m, float)
    height = max(float(here[2]), float(home_m[2]) + return_alt_m)
    points = [[here[0], here[1], height], [float(home_m[0]), float(home_m[1]), height]]
    return AutoSequence(RTL, _steps(here, points), True)
