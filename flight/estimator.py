"""Rigid-body truth (as the simulator publishes it) <-> the paper's 26-state.

Pure numpy. World frame z up (the paper's). Quaternions are scalar-first
``[w, x, y, z]``, body->world, as on the wire; the angles come from the wire's own
geometry (``messages.state.cable_angles`` / ``euler_zyx``, by hand: scipy's
``Rotation.from_quat`` would expect scalar-last). Euler angles are ZYX: ``R = Rz(psi) Ry(theta) Rx(phi)``;
body rates ``Omega = W(phi, theta) d(eta)/dt`` (paper eq. 1).

Cable angles come from the cable direction ``rho = (xi_Q - xi_P) / |xi_Q - xi_P|``:
``beta = asin(-rho_x)``, ``alpha = atan2(rho_z, -rho_y)``; their rates from the
tangential part of the relative velocity divided by the measured cable length.
"""

from __future__ import annotations

import math

import numpy as np

from common.vehicle import load_vehicle
from flight.model import QUAD_Q_OFFSET, X_INDEX

# state index of alpha_k, the first of quad k's ten entries (alpha, alpha rate, ..., psi rate)
_QUAD_X = (X_INDEX["alpha1"], X_INDEX["alpha2"])


def paper_state(
    quad_pos, quad_vel, quad_quat_wxyz, quad_body_rates, payload_pos, payload_vel
) -> np.ndarray:
    """The paper's state x (26,) from positions (m), velocities (m/s), quaternions, body rates (rad/s).

    Shapes: quad_pos, quad_vel, quad_body_rates (2, 3); quad_quat_wxyz (2, 4);
    payload_pos, payload_vel (3,). Scalar arithmetic on Python floats (for two quads, numpy's
    per-call overhead would cost more than the arithmetic), the same operations in the same
    order as messages.state's ``cable_angles`` and ``euler_zyx``; the six arctangents and four
    arcsines are numpy's, in one call each, so x is theirs to the bit (numpy's and libm's
    differ in the last bit; tests/test_paper_state.py).
    """
    qp = np.asarray(quad_pos, dtype=float).reshape(6).tolist()
    qv = np.asarray(quad_vel, dtype=float).reshape(6).tolist()
    qq = np.asarray(quad_quat_wxyz, dtype=float).reshape(8).tolist()
    rates = np.asarray(quad_body_rates, dtype=float).reshape(6).tolist()
    px, py, pz = np.asarray(payload_pos, dtype=float).reshape(3).tolist()
    vx, vy, vz = np.asarray(payload_vel, dtype=float).reshape(3).tolist()
    rho, lengths = [], []
    atan_y, atan_x, asin_of = [0.0] * 6, [0.0] * 6, [0.0] * 4
    for k in range(2):
        dx, dy, dz = qp[3 * k] - px, qp[3 * k + 1] - py, qp[3 * k + 2] - pz
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        rx, ry, rz = dx / length, dy / length, dz / length
        rho.append((rx, ry, rz))
        lengths.append(length)
        atan_y[k], atan_x[k] = rz, -ry  # alpha = atan2(rho_z, -rho_y)
        asin_of[k] = min(max(-rx, -1.0), 1.0)  # beta = asin(-rho_x)
        w, x, y, z = qq[4 * k : 4 * k + 4]
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        atan_y[2 + k], atan_x[2 + k] = 2 * (w * x + y * z), 1 - 2 * (x * x + y * y)  # phi
        asin_of[2 + k] = min(max(2 * (w * y - z * x), -1.0), 1.0)  # theta
        atan_y[4 + k], atan_x[4 + k] = 2 * (w * z + x * y), 1 - 2 * (y * y + z * z)  # psi
    atans = np.arctan2(atan_y, atan_x).tolist()
    asins = np.arcsin(asin_of).tolist()
    x = [0.0] * 26
    x[X_INDEX["x_p"]], x[X_INDEX["y_p"]], x[X_INDEX["z_p"]] = px, py, pz
    x[X_INDEX["x_p_dot"]], x[X_INDEX["y_p_dot"]], x[X_INDEX["z_p_dot"]] = vx, vy, vz
    for k, i in enumerate(_QUAD_X):
        (rx, ry, rz), length = rho[k], lengths[k]
        ux, uy, uz = qv[3 * k : 3 * k + 3]
        wx, wy, wz = ux - vx, uy - vy, uz - vz  # relative velocity
        radial = rx * wx + ry * wy + rz * wz
        # d rho / dt: the tangential part of the relative velocity over the cable length
        tx, ty, tz = (
            (wx - rx * radial) / length,
            (wy - ry * radial) / length,
            (wz - rz * radial) / length,
        )
        alpha, beta = atans[k], asins[k]
        sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
        phi, theta, psi = atans[2 + k], asins[2 + k], atans[4 + k]
        p_rate, q_rate, r_rate = rates[3 * k : 3 * k + 3]
        sf, cf = math.sin(phi), math.cos(phi)
        qs = q_rate * sf + r_rate * cf
        # angles and rates in the paper's order: alpha, beta, phi, theta, psi, each + rate;
        # alpha rate = (d rho/d alpha . rho_dot) / cos^2 beta, beta rate = d rho/d beta . rho_dot
        # (see _cable_partials), Euler rates = W^-1 Omega (eq. 1, singular at theta = +-90 deg)
        x[i : i + 10] = (
            alpha, (sa * cb * ty + ca * cb * tz) / (cb * cb),
            beta, -cb * tx + ca * sb * ty - sa * sb * tz,
            phi, p_rate + qs * math.tan(theta),
            theta, q_rate * cf - r_rate * sf,
            psi, qs / math.cos(theta),
        )  # fmt: skip
    return np.array(x)


def state_of(s) -> np.ndarray:
    """The paper's x (26,) of a rigid-body state ``s`` (messages.state.SimStateArrays, or
    sim.plant.PlantState: the same field names)."""
    return paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates, s.payload_pos, s.payload_vel)


def rigid_body_state(x, cable_length_m: float | None = None):
    """Inverse of :func:`paper_state`: x (26,) -> (quad_pos, quad_vel, quad_quat_wxyz,
    quad_body_rates, payload_pos, payload_vel) with the shapes above.

    cable_length_m defaults to the configured vehicle's cable length. Scalar arithmetic on
    Python floats, as :func:`paper_state`'s rates (the fc on sensors calls it every actuator
    step).
    """
    if cable_length_m is None:
        cable_length_m = load_vehicle().cable_length
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):  # no estimate yet (NaN), or a diverged one
        nan = np.full((2, 3), np.nan)
        return nan, nan.copy(), np.full((2, 4), np.nan), nan.copy(), nan[0].copy(), nan[1].copy()
    v = x.tolist()
    length = float(cable_length_m)
    px, pvx, py, pvy, pz, pvz = v[0:6]
    pos, vel, quats, rates = [], [], [], []
    for o in QUAD_Q_OFFSET:
        alpha, dalpha, beta, dbeta, phi, dphi, theta, dtheta, psi, dpsi = v[2 * o : 2 * o + 10]
        sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
        # rho = (-sb, -ca cb, sa cb); d rho / d alpha = (0, sa cb, ca cb);
        # d rho / d beta = (-cb, ca sb, -sa sb)
        pos.append((px - length * sb, py - length * ca * cb, pz + length * sa * cb))
        vel.append((
            pvx + length * (-cb * dbeta),
            pvy + length * (sa * cb * dalpha + ca * sb * dbeta),
            pvz + length * (ca * cb * dalpha - sa * sb * dbeta),
        ))  # fmt: skip
        quats.append(_quat_zyx(phi, theta, psi))
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        # Omega = W(phi, theta) d(eta)/dt (eq. 1)
        rates.append(
            (dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi)
        )
    return (
        np.array(pos),
        np.array(vel),
        np.array(quats),
        np.array(rates),
        np.array([px, py, pz]),
        np.array([pvx, pvy, pvz]),
    )


def _quat_zyx(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Scalar-first quaternion (w, x, y, z) of Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cs, ss = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cf * ct * cs + sf * st * ss,
        sf * ct * cs - cf * st * ss,
        cf * st * cs + sf * ct * ss,
        cf * ct * ss - sf * st * cs,
    )
