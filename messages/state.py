"""TANDEM_SIM_STATE as numpy arrays: its one encoder and one decoder, and the geometry every
consumer derives from it.

:class:`SimStateArrays` names every field as on the wire (``time_s`` for ``time_usec``);
:func:`encode_bodies` (the simulator's plant snapshot, straight to the message: one copy),
:func:`encode_sim_state` (the same for a :class:`SimStateArrays`), :func:`decode_sim_state` (one
decoded message) and :func:`sim_state_columns` (many states at once, by field, from decoded
messages or a recorded table: :class:`SimStateColumns`) are the only places the message is
built or read.

World frame z up. Cable angles per the paper's eq. (1): rho = (quad - payload) / |...| =
[-sin b, -cos a cos b, sin a cos b], so b = asin(-rho_x), a = atan2(rho_z, -rho_y).
Euler angles ZYX (body->world R = Rz(psi) Ry(theta) Rx(phi)) from scalar-first quaternions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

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
    taut = int(msg.cable_taut)
    return SimStateArrays(
        time_usec=int(msg.time_usec),
        tick=int(msg.tick),
        quad_pos=np.asarray(msg.quad_pos, float).reshape(2, 3),
        quad_vel=np.asarray(msg.quad_vel, float).reshape(2, 3),
        quad_q=np.asarray(msg.quad_q, float).reshape(2, 4),
        quad_rates=np.asarray(msg.quad_rates, float).reshape(2, 3),
        payload_pos=np.asarray(msg.payload_pos, float),
        payload_vel=np.asarray(msg.payload_vel, float),
        cable_tension=np.asarray(msg.cable_tension, float),
        cable_taut=np.array([bool(taut & 1), bool(taut & 2)]),
        rotor_speed=np.asarray(msg.rotor_speed, float),
        sim_status=int(msg.sim_status),
    )


@dataclass(frozen=True)
class SimStateColumns:
    """K TANDEM_SIM_STATEs by field, in arrival order: :class:`SimStateArrays`'s fields with a
    leading K axis (read-only arrays); world frame z up, SI."""

    time_usec: np.ndarray  # (K,) int64 sim time, us
    tick: np.ndarray  # (K,) int64
    quad_pos: np.ndarray  # (K, 2, 3) m
    quad_vel: np.ndarray  # (K, 2, 3) m/s
    quad_q: np.ndarray  # (K, 2, 4) w, x, y, z body->world
    quad_rates: np.ndarray  # (K, 2, 3) rad/s body FLU
    payload_pos: np.ndarray  # (K, 3) m
    payload_vel: np.ndarray  # (K, 3) m/s
    cable_tension: np.ndarray  # (K, 2) N
    cable_taut: np.ndarray  # (K, 2) bool
    rotor_speed: np.ndarray  # (K, 8) rad/s
    sim_status: np.ndarray  # (K,) int64

    def __len__(self) -> int:
        return len(self.time_usec)

    def row(self, k: int) -> SimStateArrays:
        """State ``k`` (its arrays are views of the columns)."""
        return SimStateArrays(
            time_usec=int(self.time_usec[k]),
            tick=int(self.tick[k]),
            quad_pos=self.quad_pos[k],
            quad_vel=self.quad_vel[k],
            quad_q=self.quad_q[k],
            quad_rates=self.quad_rates[k],
            payload_pos=self.payload_pos[k],
            payload_vel=self.payload_vel[k],
            cable_tension=self.cable_tension[k],
            cable_taut=self.cable_taut[k],
            rotor_speed=self.rotor_speed[k],
            sim_status=int(self.sim_status[k]),
        )

    def take(self, rows) -> SimStateColumns:
        """The states at ``rows`` (indices or a (K,) bool mask), in that order."""
        return SimStateColumns(**{f: _read_only(v[rows]) for f, v in vars(self).items()})

    @classmethod
    def of(cls, states: Sequence[SimStateArrays]) -> SimStateColumns:
        """The columns of ``states``, in order."""
        return sim_state_columns(lambda name: [getattr(s, name) for s in states], len(states))


_INT_FIELDS = ("time_usec", "tick", "sim_status")
_SHAPES = {
    "quad_pos": (2, 3), "quad_vel": (2, 3), "quad_q": (2, 4), "quad_rates": (2, 3),
    "payload_pos": (3,), "payload_vel": (3,), "cable_tension": (2,), "rotor_speed": (8,),
}  # fmt: skip


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def decode_sim_state_columns(msgs: Sequence) -> SimStateColumns:
    """The columns of many decoded TANDEM_SIM_STATE messages, in order (a 30 s lockstep
    flight's 3,000 states in a few ms: no per-state object)."""
    return sim_state_columns(lambda name: [getattr(m, name) for m in msgs], len(msgs))


def sim_state_columns(column: Callable[[str], Sequence], n: int) -> SimStateColumns:
    """``n`` TANDEM_SIM_STATEs from their wire fields by column, ``column(name)`` giving the
    field of every state in order (decoded messages' attributes, a recorded table's column,
    or :class:`SimStateArrays` rows); state k as :func:`decode_sim_state` builds it."""
    out = {f: np.array(column(f), float).reshape((n, *shape)) for f, shape in _SHAPES.items()}
    for f in _INT_FIELDS:
        out[f] = np.array(column(f), np.int64).reshape(n)
    taut = column("cable_taut")
    if n and np.ndim(taut[0]) == 0:  # the wire's bits: bit 0 = cable 1, bit 1 = cable 2
        bits = np.array(taut, np.int64).reshape(n)
        out["cable_taut"] = np.stack([(bits & 1) != 0, (bits & 2) != 0], axis=1)
    else:  # rows' (2,) bools
        out["cable_taut"] = np.array(taut, bool).reshape(n, 2)
    return SimStateColumns(**{f: _read_only(v) for f, v in out.items()})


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
