"""Divergence checks (numba, run after every physics step) and their human-readable reasons.

A run diverges on any non-finite state value, a quad tilt (angle between body z and
world z) above the limit, a cable |beta| above the limit (beta = asin(-rho_x) from the
cable vector, paper eq. 1), or any body leaving the geofence box.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim import layout as L

NONE = 0
NON_FINITE = 1
TILT = 2  # + quad index (0, 1)
BETA = 4  # + cable index (0, 1)
GEOFENCE = 6  # + body index (0, 1 = quads, 2 = payload)


def limits(divergence_cfg) -> np.ndarray:
    """Pack the limits (8,): cos(max tilt), sin(max beta), geofence min (3), max (3)."""
    out = np.zeros(8)
    out[0] = math.cos(math.radians(divergence_cfg.max_tilt_deg))
    out[1] = math.sin(math.radians(divergence_cfg.max_cable_beta_deg))
    out[2:5] = divergence_cfg.geofence_min_m
    out[5:8] = divergence_cfg.geofence_max_m
    return out


@njit(cache=True)
def check(x, lim):
    """(code, value) for state ``x``: code NONE if healthy; value = tilt/beta in deg."""
    for i in range(L.NX):
        if not math.isfinite(x[i]):
            return NON_FINITE, 0.0
    for k in range(2):
        q = L.QUAT[k]
        n2 = x[q] ** 2 + x[q + 1] ** 2 + x[q + 2] ** 2 + x[q + 3] ** 2
        cos_tilt = 1.0 - 2.0 * (x[q + 1] ** 2 + x[q + 2] ** 2) / n2
        if cos_tilt < lim[0]:
            return TILT + k, math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
    for k in range(2):
        p = L.POS[k]
        dx = x[p] - x[L.POS[2]]
        dy = x[p + 1] - x[L.POS[2] + 1]
        dz = x[p + 2] - x[L.POS[2] + 2]
        sin_beta = -dx / math.sqrt(dx * dx + dy * dy + dz * dz)
        if abs(sin_beta) > lim[1]:
            return BETA + k, math.degrees(math.asin(max(-1.0, min(1.0, sin_beta))))
    for body in range(3):
        p = L.POS[body]
        for i in range(3):
            if x[p + i] < lim[2 + i] or x[p + i] > lim[5 + i]:
                return GEOFENCE + body, 0.0
    return NONE, 0.0


def reason(code: int, value: float) -> str:
    """The message for a divergence ``code`` (see :func:`check`)."""
    if code == NON_FINITE:
        return "non-finite state"
    if code in (TILT, TILT + 1):
        return f"tilt of quad {code - TILT + 1} reached {value:.1f} deg"
    if code in (BETA, BETA + 1):
        return f"cable {code - BETA + 1} beta reached {value:.1f} deg"
    body = ("quad 1", "quad 2", "payload")[code - GEOFENCE]
    return f"{body} left geofence"
