"""The EKF's arithmetic (flight/ekf.py) as numba kernels: one IMU step (prediction and gyro
fusion) and one motion-capture body. Pure functions on arrays; the filter's bookkeeping
(history, rewinds, gating decisions, flags) stays in flight/ekf.py.

Layout of z (45,): x (26, paper order) | gyro biases (6) | disturbance (13). Frames: world
z up, body FLU. ``cache=True``: a fresh environment compiles once (seconds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flight.model import _rk4_step

N_X, B0, D0, N_Z = 26, 26, 32, 45
EULER = (10, 20)  # phi_k in x; theta_k, psi_k at +2, +4, each rate at +1
ALPHA = (6, 16)  # alpha_k in x; beta_k at +2


@njit(cache=True)
def update(z, P, y, H, R):
    """Kalman update of (z, P) by innovation y (m,), H (m, 45), R (m, m): (z, P, NIS)."""
    PHt = P @ H.T
    S = H @ PHt + R
    Si_y = np.linalg.solve(S, y)
    nis = float(y @ Si_y)
    K = np.linalg.solve(S, PHt.T).T  # (45, m)
    z = z + K @ y
    P = P - K @ PHt.T
    return z, 0.5 * (P + P.T), nis


@njit(cache=True)
def innovation_nis(P, y, H, R) -> float:
    """The normalised innovation squared of y under (P, H, R), without an update."""
    S = H @ P @ H.T + R
    return float(y @ np.linalg.solve(S, y))


@njit(cache=True)
def imu_step(z, P, u, gyro, with_gyro, F, Bd, Q, gyro_var, h, params):
    """Prior -> posterior over one IMU step of h s with rotor speeds u (8,): RK4 on the model
    plus the disturbance's effect ``Bd d``; ``P <- F P F^T + Q``; then the gyro samples
    gyro (2, 3) rad/s (``omega = W(phi, theta) deta + b``) if ``with_gyro``."""
    x = _rk4_step(z[:N_X].copy(), u, h, params) + Bd @ z[D0:]
    zn = z.copy()
    zn[:N_X] = x
    Pn = F @ P @ F.T + Q
    if not with_gyro:
        return zn, Pn
    H = np.zeros((6, N_Z))
    y = np.empty(6)
    for k in range(2):
        e = EULER[k]
        phi, theta = zn[e], zn[e + 2]
        dphi, dtheta, dpsi = zn[e + 1], zn[e + 3], zn[e + 5]
        sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
        b = B0 + 3 * k
        r = 3 * k
        y[r] = gyro[k, 0] - (dphi - st * dpsi + zn[b])
        y[r + 1] = gyro[k, 1] - (cf * dtheta + sf * ct * dpsi + zn[b + 1])
        y[r + 2] = gyro[k, 2] - (-sf * dtheta + cf * ct * dpsi + zn[b + 2])
        H[r, e + 1] = 1.0
        H[r, e + 5] = -st
        H[r, e + 2] = -ct * dpsi
        H[r + 1, e + 3] = cf
        H[r + 1, e + 5] = sf * ct
        H[r + 1, e] = -sf * dtheta + cf * ct * dpsi
        H[r + 1, e + 2] = -sf * st * dpsi
        H[r + 2, e + 3] = -sf
        H[r + 2, e + 5] = cf * ct
        H[r + 2, e] = -cf * dtheta - sf * ct * dpsi
        H[r + 2, e + 2] = -cf * st * dpsi
        for i in range(3):
            H[r + i, b + i] = 1.0
    R = np.eye(6) * gyro_var
    zn, Pn, _ = update(zn, Pn, y, H, R)
    return zn, Pn


@njit(cache=True)
def quad_pose_model(z, body, length_m):
    """(innovation-ready prediction (6,), H (6, 45)) of quad ``body``'s mocap pose: position
    ``xi_P + L rho(alpha, beta)`` and ZYX Euler angles."""
    a = ALPHA[body]
    e = EULER[body]
    alpha, beta = z[a], z[a + 2]
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)
    pred = np.empty(6)
    pred[0] = z[0] - length_m * sb
    pred[1] = z[2] - length_m * ca * cb
    pred[2] = z[4] + length_m * sa * cb
    pred[3], pred[4], pred[5] = z[e], z[e + 2], z[e + 4]
    H = np.zeros((6, N_Z))
    H[0, 0] = H[1, 2] = H[2, 4] = 1.0
    H[1, a] = length_m * sa * cb
    H[2, a] = length_m * ca * cb
    H[0, a + 2] = -length_m * cb
    H[1, a + 2] = length_m * ca * sb
    H[2, a + 2] = -length_m * sa * sb
    H[3, e] = H[4, e + 2] = H[5, e + 4] = 1.0
    return pred, H
