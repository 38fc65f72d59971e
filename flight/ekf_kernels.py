"""The EKF's arithmetic (flight/ekf.py) as numba kernels: one IMU step (prediction and gyro
fusion), the accelerometer's model and one motion-capture body. Pure functions on arrays; the
filter's bookkeeping (history, rewinds, gating decisions, flags) stays in flight/ekf.py.

Layout of z (52,): x (26, paper order) | gyro biases (6) | accelerometer biases (6) |
disturbance (13) | the quads' mass (1, kg, both: the model's thrust-to-mass ratio). Frames: world z up, body FLU. ``cache=True``: a fresh environment compiles
once (seconds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flight.model import QUAD_Q_OFFSET
from flight.model_kernels import (
    _P_G,
    _P_LR,
    _P_MQ,
    _accelerations,
    _cable,
    _rk4_step,
    _rotation_and_partials,
    _v3,
)

N_X, B0, A0, D0, M0, N_Z = 26, 26, 32, 38, 51, 52
N_D = M0 - D0  # 13 generalized accelerations
MASS_STEP_KG = 1e-4  # finite-difference step of the prediction's mass column
EULER = (10, 20)  # phi_k in x; theta_k, psi_k at +2, +4, each rate at +1
ALPHA = (6, 16)  # alpha_k in x; beta_k at +2


@njit(cache=True)
def _whiten(S, PHt, y):
    """With S = L L^T (m, m; Cholesky by hand, m <= 6: no LAPACK call): (W = PHt L^-T (n, m),
    v = L^-1 y (m,)), so that the gain's K y = W v, K S K^T = W W^T and the NIS is v . v."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    n = PHt.shape[0]
    W = np.empty((n, m))
    for r in range(n):
        for i in range(m):
            s = PHt[r, i]
            for k in range(i):
                s -= W[r, k] * L[i, k]
            W[r, i] = s / L[i, i]
    v = np.empty(m)
    for i in range(m):
        s = y[i]
        for k in range(i):
            s -= L[i, k] * v[k]
        v[i] = s / L[i, i]
    return W, v


@njit(cache=True)
def _apply(z, P, W, v):
    """(z + W v, P - W W^T) of a whitened update (:func:`_whiten`); P exactly symmetric (each
    pair of entries computed once)."""
    n, m = W.shape
    zn = z + W @ v
    Pn = np.empty_like(P)
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(m):
                s += W[i, k] * W[j, k]
            Pn[i, j] = P[i, j] - s
            Pn[j, i] = Pn[i, j]
    return zn, Pn


@njit(cache=True)
def update(z, P, y, H, R):
    """Kalman update of (z, P) by innovation y (m,), H (m, 52), R (m, m): (z, P, NIS)."""
    PHt = P @ H.T
    W, v = _whiten(H @ PHt + R, PHt, y)
    zn, Pn = _apply(z, P, W, v)
    return zn, Pn, float(v @ v)


@njit(cache=True)
def gated_update(z, P, y, H, R, gate, reset_var, may_reset):
    """One motion-capture body: its NIS under (P, H, R); fused if it is within ``gate``, else
    (``may_reset``) fused after adding ``reset_var`` (52,) to P's diagonal (the estimate is
    off), else not. Returns (z, P, NIS, 0 fused / 1 rejected / 2 reset and fused)."""
    PHt = P @ H.T
    W, v = _whiten(H @ PHt + R, PHt, y)
    nis = float(v @ v)
    if nis <= gate:
        zn, Pn = _apply(z, P, W, v)
        return zn, Pn, nis, 0
    if not may_reset:
        return z, P, nis, 1
    Pr = P.copy()
    for i in range(P.shape[0]):
        Pr[i, i] += reset_var[i]
    PHt = Pr @ H.T
    W, v = _whiten(H @ PHt + R, PHt, y)
    zn, Pn = _apply(z, Pr, W, v)
    return zn, Pn, nis, 2


@njit(cache=True)
def propagate(P, G, Q):
    """F P F^T + Q (52, 52) for F whose rows on x are G (26, 52) and whose other rows are the
    identity's (the biases, disturbance and mass are random walks): half the dense products."""
    n_x = G.shape[0]
    low = np.ascontiguousarray(P[n_x:]) @ G.T  # (26, 26): F P F^T below x, left of it
    top = (G @ P) @ G.T
    Pn = P + Q
    for i in range(n_x):
        for j in range(n_x):
            Pn[i, j] = top[i, j] + Q[i, j]
    for i in range(P.shape[0] - n_x):
        for j in range(n_x):
            Pn[n_x + i, j] = low[i, j] + Q[n_x + i, j]
            Pn[j, n_x + i] = low[i, j] + Q[j, n_x + i]
    return Pn


@njit(cache=True)
def with_mass(params, mass_kg):
    """The packed vehicle parameters with the quads' mass ``mass_kg``."""
    p = params.copy()
    p[_P_MQ] = mass_kg
    return p


@njit(cache=True)
def imu_step(
    z, P, u, gyro, with_gyro, accel, with_accel, F, Bd, Q, noise, gate_accel, h, params, dqdd
):
    """Prior -> posterior over one IMU step of h s with rotor speeds u (8,): RK4 on the model
    (with the state's quad mass) plus the disturbance's effect ``Bd d``; ``P <- F P F^T + Q``,
    F's mass column by a finite difference of the RK4 step; then the gyro samples
    gyro (2, 3) rad/s (``omega = W(phi, theta) deta + b``) if ``with_gyro``, then the
    accelerometers accel (2, 3) m/s^2 (:func:`accel_model`) if ``with_accel`` and their
    6-dof NIS is within ``gate_accel``. ``noise`` (15,): per-sample gyro and accelerometer
    variance, then the white accelerations' per-sample variance on each coordinate (13,):
    they are in the quads' accelerations the accelerometers measure, hence in their R as
    ``H_d diag(q^2 / h) H_d^T`` (H_d: the accelerometers' H on d, which enters as they do).
    ``dqdd`` (13, 26): the accelerations' Jacobian at the step (:func:`accel_jacobian`).
    Returns (z, P, the accelerometers' NIS, -1.0 when not measured)."""
    p = with_mass(params, z[M0])
    x = _rk4_step(z[:N_X].copy(), u, h, p) + Bd @ z[D0:M0]
    heavier = _rk4_step(z[:N_X].copy(), u, h, with_mass(params, z[M0] + MASS_STEP_KG))
    G = F[:N_X].copy()
    G[:, M0] = (heavier + Bd @ z[D0:M0] - x) / MASS_STEP_KG
    zn = z.copy()
    zn[:N_X] = x
    Pn = propagate(P, G, Q)
    if with_gyro:
        zn, Pn = _fuse_gyro(zn, Pn, gyro, noise[0])
    nis = -1.0
    if with_accel:
        pred, H = accel_model(zn, u, p, dqdd)
        heavier_f, _ = accel_model(zn, u, with_mass(params, zn[M0] + MASS_STEP_KG), dqdd)
        H[:, M0] = (heavier_f - pred) / MASS_STEP_KG
        y = accel.reshape(6) - pred
        Hd = np.ascontiguousarray(H[:, D0:M0])
        R = np.eye(6) * noise[1] + (Hd * noise[2:]) @ Hd.T
        zn, Pn, nis, _ = gated_update(zn, Pn, y, H, R, gate_accel, np.empty(0), False)
    return zn, Pn, nis


@njit(cache=True)
def imu_steps(
    z, P, us, gyro, with_gyro, accel, with_accel, dqdd, known, F, Bd, Q, noise, gate_accel, h,
    params,
):  # fmt: skip
    """n IMU steps (:func:`imu_step`) from the posterior (z, P) before the first, in one call:
    us (n, 8), gyro and accel (n, 2, 3), with_gyro and with_accel (n,); dqdd (n, 13, 26)
    where ``known`` (n,), else filled in here at the step's prior (:func:`accel_jacobian`,
    for a step that fuses the accelerometers; a rewind runs the step again on the same).
    Returns (every step's z (n, 52), P (n, 52, 52), the accelerometers' NIS (n,), -1.0 where
    not measured)."""
    n = us.shape[0]
    zs, Ps, nis = np.empty((n, N_Z)), np.empty((n, N_Z, N_Z)), np.empty(n)
    for i in range(n):
        if with_accel[i] and not known[i]:
            dqdd[i] = accel_jacobian(z, us[i], with_mass(params, z[M0]))
        z, P, nis[i] = imu_step(
            z, P, us[i], gyro[i], with_gyro[i], accel[i], with_accel[i], F, Bd, Q, noise,
            gate_accel, h, params, dqdd[i],
        )  # fmt: skip
        zs[i], Ps[i] = z, P
    return zs, Ps, nis


@njit(cache=True)
def _fuse_gyro(zn, Pn, gyro, gyro_var):
    """Both quads' gyro samples (2, 3) rad/s into (z, P)."""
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
def accel_jacobian(z, u, p):
    """d qdd / d x (13, 26) of the model's accelerations at z's x (paper order: coordinate i
    at 2 i, its rate at 2 i + 1) with rotor speeds u (8,): central differences (step 1e-6,
    SI). At the state, not at trim: the accelerometer is precise enough that the trim
    Jacobian's error in flight made the filter overconfident (docs/estimation.md)."""
    out = np.empty((N_D, N_X))
    q = z[0:N_X:2].copy()
    qd = z[1:N_X:2].copy()
    eps = 1e-6
    for c in range(N_X):
        i = c // 2
        if c % 2 == 0:
            q[i] += eps
            hi = _accelerations(q, qd, u, p)
            q[i] -= 2 * eps
            lo = _accelerations(q, qd, u, p)
            q[i] += eps
        else:
            qd[i] += eps
            hi = _accelerations(q, qd, u, p)
            qd[i] -= 2 * eps
            lo = _accelerations(q, qd, u, p)
            qd[i] += eps
        for r in range(N_D):
            out[r, c] = (hi[r] - lo[r]) / (2 * eps)
    return out


@njit(cache=True)
def accel_model(z, u, p, dqdd):
    """(prediction (6,), H (6, 51)) of both quads' accelerometers (body FLU, m/s^2, quad 1
    then quad 2) with rotor speeds u (8,): ``R_k^T (a_Qk + g e_z) + b_a,k``, the quad's
    acceleration ``a_Qk = a_P + L (rho_a dda + rho_b ddb + rho_aa da^2 + 2 rho_ab da db +
    rho_bb db^2)`` from the model's accelerations plus the disturbance d (thrust and cable
    tension both in). H: the geometry's partials exact, the accelerations' through ``dqdd``
    (13, 26), d qdd / d x (the filter passes the linear model's, about trim, as its
    covariance does)."""
    q = z[0:N_X:2].copy()
    qd = z[1:N_X:2].copy()
    qdd = _accelerations(q, qd, u, p) + z[D0:M0]
    lr, g = p[_P_LR], p[_P_G]
    pred = np.empty(6)
    H = np.zeros((6, N_Z))
    dw = np.zeros((3, N_X))  # d w / d x, w = a_Q + g e_z (world)
    for k in range(2):
        o = QUAD_Q_OFFSET[k]
        rho, r_a, r_b, r_aa, r_ab, r_bb = _cable(q[o], q[o + 1], q)
        da, db, dda, ddb = qd[o], qd[o + 1], qdd[o], qdd[o + 1]
        w = qdd[0:3] + lr * (r_a * dda + r_b * ddb)
        w = w + lr * (r_aa * da * da + 2.0 * r_ab * da * db + r_bb * db * db)
        w[2] += g
        # third partials of rho: r_aaa = r_abb = -r_a, r_bbb = -r_b, r_aab below
        sa, ca, sb = np.sin(q[o]), np.cos(q[o]), np.sin(q[o + 1])
        r_aab = _v3(0.0, -ca * sb, sa * sb, q)
        d_alpha = lr * (r_aa * dda + r_ab * ddb - r_a * (da * da + db * db) + 2.0 * r_aab * da * db)
        d_beta = lr * (
            r_ab * dda + r_bb * ddb + r_aab * da * da - 2.0 * r_a * da * db - r_b * db * db
        )
        d_da = lr * (2.0 * r_aa * da + 2.0 * r_ab * db)
        d_db = lr * (2.0 * r_ab * da + 2.0 * r_bb * db)
        # through the accelerations: d w / d qdd on the payload rows and this cable's
        for c in range(N_X):
            for i in range(3):
                dw[i, c] = dqdd[i, c] + lr * (r_a[i] * dqdd[o, c] + r_b[i] * dqdd[o + 1, c])
        for i in range(3):
            dw[i, 2 * o] += d_alpha[i]
            dw[i, 2 * o + 2] += d_beta[i]
            dw[i, 2 * o + 1] += d_da[i]
            dw[i, 2 * o + 3] += d_db[i]
        R, dR = _rotation_and_partials(q[o + 2], q[o + 3], q[o + 4], q)
        for i in range(3):  # body axis i: f_i = R[:, i] . w
            r = 3 * k + i
            pred[r] = R[0, i] * w[0] + R[1, i] * w[1] + R[2, i] * w[2] + z[A0 + r]
            for c in range(N_X):
                H[r, c] = R[0, i] * dw[0, c] + R[1, i] * dw[1, c] + R[2, i] * dw[2, c]
            for e in range(3):  # the Euler angles' own partials
                de = dR[e, 0, i] * w[0] + dR[e, 1, i] * w[1] + dR[e, 2, i] * w[2]
                H[r, 2 * (o + 2 + e)] += de
            for j in range(3):
                H[r, D0 + j] = R[j, i]
            H[r, D0 + o] = lr * (R[0, i] * r_a[0] + R[1, i] * r_a[1] + R[2, i] * r_a[2])
            H[r, D0 + o + 1] = lr * (R[0, i] * r_b[0] + R[1, i] * r_b[1] + R[2, i] * r_b[2])
            H[r, A0 + r] = 1.0
    return pred, H


@njit(cache=True)
def quad_pose_model(z, body, length_m):
    """(innovation-ready prediction (6,), H (6, 51)) of quad ``body``'s mocap pose: position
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
