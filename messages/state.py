"""TANDEM_SIM_STATE as numpy arrays: its one encoder and one decoder, and the geometry every
consumer derives from it.

:class:`SimStateArrays` names every field as on the wire (``time_s`` for ``time_usec``);
:func:`encode_bodies` (the simulator's plant snapshot, straight to the message: one copy),
:func:`encode_sim_state` (the same for a :class:`SimStateArrays`) and :func:`sim_state_of` (a
decoded message through :func:`decode_sim_state`, or a row of a recorded table) are the only
places the message is built or read.

World frame z up. Cable angles per the paper's eq. (1): rho = (quad - payload) / |...| =
[-sin b, -cos a cos b, sin a cos b], so b = asin(-rho_x), a = atan2(rho_z, -rho_y).
Euler angles ZYX (body->world R = Rz(psi) Ry(theta) Rx(phi)) from scalar-first quaternions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class SimStateArrays:
    """One TANDEM_SIM_STATE; world frame z up, SI."""

    time_usec: int  # sim time, us
    tick: int
    quad_pos: np.ndarray  # (2, 3) m
    quad_vel: np.ndarray  # (2, 3) m/s
    quad_q: np.ndarray  # (2, 4) w, x, y, z body->world
    quad_rates: np.ndarray  # (2, 3) rad/s body FLU
    payload_pos: np.ndarray  # (3,) m
    payload_vel: np.ndarray  # (3,) m/s
    cable_tension: np.ndarray  # (2,) N
    cable_taut: np.ndarray  # (2,) bool
    rotor_speed: np.ndarray  # (8,) rad/s
    sim_status: int

    @property
    def time_s(self) -> float:
        """Sim time, s."""
        return self.time_usec * 1e-6


class Bodies(Protocol):
    """The bodies' part of a state, as :class:`SimStateArrays` (and the simulator's plant
    snapshot) name it (read only); world frame z up, SI."""

    @property
    def quad_pos(self) -> np.ndarray: ...  # (2, 3) m
    @property
    def quad_vel(self) -> np.ndarray: ...  # (2, 3) m/s
    @property
    def quad_q(self) -> np.ndarray: ...  # (2, 4) w, x, y, z body->world
    @property
    def quad_rates(self) -> np.ndarray: ...  # (2, 3) rad/s body FLU
    @property
    def payload_pos(self) -> np.ndarray: ...  # (3,) m
    @property
    def payload_vel(self) -> np.ndarray: ...  # (3,) m/s
    @property
    def cable_tension(self) -> np.ndarray: ...  # (2,) N
    @property
    def cable_taut(self) -> np.ndarray: ...  # (2,) bool
    @property
    def rotor_speed(self) -> np.ndarray: ...  # (8,) rad/s


def encode_sim_state(s: SimStateArrays):
    """The TANDEM_SIM_STATE message of ``s``."""
    return encode_bodies(s, s.time_usec, s.tick, s.sim_status)


def encode_bodies(s: Bodies, time_usec: int, tick: int, sim_status: int):
    """The TANDEM_SIM_STATE message of bodies ``s`` at sim time ``time_usec`` (us), ``tick``,
    ``sim_status`` (cable_taut packed as bit 0 = cable 1, bit 1 = cable 2)."""
    # imported here: the geometry below serves pure cores (flight/estimator.py), which must
    # not pull in pymavlink
    from messages.dialect import mavlink as mav

    return mav.MAVLink_tandem_sim_state_message(
        time_usec=time_usec,
        tick=tick,
        quad_pos=np.asarray(s.quad_pos).reshape(-1).tolist(),
        quad_vel=np.asarray(s.quad_vel).reshape(-1).tolist(),
        quad_q=np.asarray(s.quad_q).reshape(-1).tolist(),
        quad_rates=np.asarray(s.quad_rates).reshape(-1).tolist(),
        payload_pos=np.asarray(s.payload_pos).tolist(),
        payload_vel=np.asarray(s.payload_vel).tolist(),
        cable_tension=np.asarray(s.cable_tension).tolist(),
        cable_taut=int(s.cable_taut[0]) | (int(s.cable_taut[1]) << 1),
        sim_status=sim_status,
        rotor_speed=np.asarray(s.rotor_speed).tolist(),
    )


def decode_sim_state(msg) -> SimStateArrays:
    """Arrays of one decoded TANDEM_SIM_STATE message."""
    return sim_state_of(lambda name: getattr(msg, name))


def sim_state_of(field: Callable[[str], Any]) -> SimStateArrays:
    """Arrays of one TANDEM_SIM_STATE from its wire fields, ``field(name)`` giving each (a
    decoded message's attribute, or one row of a recorded table's column)."""
    taut = int(field("cable_taut"))
    return SimStateArrays(
        time_usec=int(field("time_usec")),
        tick=int(field("tick")),
        quad_pos=np.asarray(field("quad_pos"), float).reshape(2, 3),
        quad_vel=np.asarray(field("quad_vel"), float).reshape(2, 3),
        quad_q=np.asarray(field("quad_q"), float).reshape(2, 4),
        quad_rates=np.asarray(field("quad_rates"), float).reshape(2, 3),
        payload_pos=np.asarray(field("payload_pos"), float),
        payload_vel=np.asarray(field("payload_vel"), float),
        cable_tension=np.asarray(field("cable_tension"), float),
        cable_taut=np.array([bool(taut & 1), bool(taut & 2)]),
        rotor_speed=np.asarray(field("rotor_speed"), float),
        sim_status=int(field("sim_status")),
    )


def cable_angles(quad_pos, payload_pos) -> tuple[np.ndarray, np.ndarray]:
    """(alpha (..., 2), beta (..., 2)) rad from quad positions (..., 2, 3) and payload (..., 3)."""
    d = np.asarray(quad_pos, float) - np.asarray(payload_pos, float)[..., None, :]
    rho = d / np.linalg.norm(d, axis=-1, keepdims=True)
    beta = np.arcsin(np.clip(-rho[..., 0], -1.0, 1.0))
    alpha = np.arctan2(rho[..., 2], -rho[..., 1])
    return alpha, beta


def euler_zyx(q_wxyz) -> np.ndarray:
    """(phi, theta, psi) (..., 3) rad of scalar-first quaternions (..., 4), normalized here
    (float32 on the wire is unit only to ~1e-7)."""
    q = np.asarray(q_wxyz, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)
