"""Internal z-up frames <-> MAVLink NED/FRD, in one place.

Internal world frame (the paper's): x, y horizontal, z up, gravity along -z.
Internal body frame: FLU (x forward, y left, z = thrust axis, up).
MAVLink standard messages: world NED (x north, y east, z down), body FRD.

Mapping (chosen): north = x, east = -y, down = -z, i.e. NED = T @ zup with
T = diag(1, -1, -1), a rotation by pi about x. The same T maps body FLU <-> FRD,
so one proper rotation serves world and body, x (forward / north) is unchanged,
and an attitude converts by sign changes only: R_ned = T R_zup T, which for a
scalar-first quaternion (w, x, y, z) is (w, x, -y, -z). The alternative ENU
reading (north = y, east = x) would mix axes in the attitude conversion.
Consequence: a yaw of +psi about z-up is -psi about NED down; heading 0 = +x.

All functions take arrays whose LAST axis holds the components ((3,), (n, 3),
(4,), (n, 4)) and return new float arrays; each map is its own inverse.
Quaternions are scalar-first (w, x, y, z) on the wire and here; scipy's
``Rotation.from_quat`` is scalar-last by default: use :func:`wxyz_to_xyzw` /
:func:`xyzw_to_wxyz` where the two meet.
"""

from __future__ import annotations

import numpy as np

ZUP_TO_NED = np.diag([1.0, -1.0, -1.0])
"""T: NED = T @ zup (world) and FRD = T @ FLU (body); T is its own inverse."""

_VEC_SIGN = np.array([1.0, -1.0, -1.0])
_QUAT_SIGN = np.array([1.0, 1.0, -1.0, -1.0])


def _vec(v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"expected a last axis of 3 components, got shape {a.shape}")
    return a * _VEC_SIGN


def _quat(q) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"expected a last axis of 4 components (w, x, y, z), got {a.shape}")
    return a * _QUAT_SIGN


def zup_to_ned(v) -> np.ndarray:
    """World position or velocity (..., 3) z-up -> NED: (x, -y, -z), m or m/s."""
    return _vec(v)


def ned_to_zup(v) -> np.ndarray:
    """World position or velocity (..., 3) NED -> z-up: (n, -e, -d), m or m/s."""
    return _vec(v)


def flu_to_frd(v) -> np.ndarray:
    """Body vector (..., 3), e.g. body rates rad/s, FLU -> FRD: (p, -q, -r)."""
    return _vec(v)


def frd_to_flu(v) -> np.ndarray:
    """Body vector (..., 3) FRD -> FLU."""
    return _vec(v)


def quat_zup_to_ned(q) -> np.ndarray:
    """Attitude body(FLU)->world(z-up) -> body(FRD)->world(NED), scalar-first (..., 4)."""
    return _quat(q)


def quat_ned_to_zup(q) -> np.ndarray:
    """Attitude body(FRD)->world(NED) -> body(FLU)->world(z-up), scalar-first (..., 4)."""
    return _quat(q)


def wxyz_to_xyzw(q) -> np.ndarray:
    """Scalar-first (wire) -> scalar-last (scipy ``Rotation.from_quat``), (..., 4)."""
    return np.roll(np.asarray(q, dtype=float), -1, axis=-1)


def xyzw_to_wxyz(q) -> np.ndarray:
    """Scalar-last (scipy ``Rotation.as_quat``) -> scalar-first (wire), (..., 4)."""
    return np.roll(np.asarray(q, dtype=float), 1, axis=-1)
