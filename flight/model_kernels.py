"""The compiled kernels of :mod:`flight.model` (numba, ``cache=True``): the paper's EL model,
M(q) qdd = Q(q, u) - c(q, qd) - G(q), its RK4 step and the quads' positions, on the packed
parameter vector of :func:`flight.model.pack_params` (layout ``_P_*`` below). Arrays are
float64, or complex128 for the complex-step Jacobians (:mod:`flight.linearize`); shapes and
frames as :class:`flight.model.PaperModel` documents them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flight.model import N_Q, N_X, QUAD_Q_OFFSET

# layout of the packed parameter vector handed to the compiled kernels
_P_MQ, _P_MP, _P_IXX, _P_IYY, _P_IZZ, _P_G, _P_LQ, _P_LR, _P_KF, _P_KM = range(10)


@njit(cache=True)
def _v3(a0, a1, a2, like):
    """A (3,) vector of like's dtype (float64, or complex128 for complex-step derivatives)."""
    out = np.empty(3, like.dtype)
    out[0], out[1], out[2] = a0, a1, a2
    return out


@njit(cache=True)
def _cable(a, b, like):
    """rho and its first and second partials in alpha, beta (each (3,))."""
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    rho = _v3(-sb, -ca * cb, sa * cb, like)
    r_a = _v3(0.0, sa * cb, ca * cb, like)
    r_b = _v3(-cb, ca * sb, -sa * sb, like)
    r_aa = _v3(0.0, ca * cb, -sa * cb, like)
    r_ab = _v3(0.0, -sa * sb, -ca * sb, like)
    r_bb = _v3(sb, ca * cb, -sa * cb, like)
    return rho, r_a, r_b, r_aa, r_ab, r_bb


@njit(cache=True)
def _rotation_and_partials(phi, theta, psi, like):
    """R = Rz(psi) Ry(theta) Rx(phi) (3,3) and dR/d(phi, theta, psi) stacked (3,3,3)."""
    sf, cf = np.sin(phi), np.cos(phi)
    st, ct = np.sin(theta), np.cos(theta)
    ss, cs = np.sin(psi), np.cos(psi)
    R = np.empty((3, 3), like.dtype)
    R[0, 0] = cs * ct
    R[0, 1] = cs * st * sf - ss * cf
    R[0, 2] = cs * st * cf + ss * sf
    R[1, 0] = ss * ct
    R[1, 1] = ss * st * sf + cs * cf
    R[1, 2] = ss * st * cf - cs * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf
    d = np.zeros((3, 3, 3), like.dtype)
    # d/dphi
    d[0, 0, 1] = cs * st * cf + ss * sf
    d[0, 1, 1] = ss * st * cf - cs * sf
    d[0, 2, 1] = ct * cf
    d[0, 0, 2] = -cs * st * sf + ss * cf
    d[0, 1, 2] = -ss * st * sf - cs * cf
    d[0, 2, 2] = -ct * sf
    # d/dtheta
    d[1, 0, 0] = -cs * st
    d[1, 1, 0] = -ss * st
    d[1, 2, 0] = -ct
    d[1, 0, 1] = cs * ct * sf
    d[1, 1, 1] = ss * ct * sf
    d[1, 2, 1] = -st * sf
    d[1, 0, 2] = cs * ct * cf
    d[1, 1, 2] = ss * ct * cf
    d[1, 2, 2] = -st * cf
    # d/dpsi
    d[2, 0, 0] = -ss * ct
    d[2, 1, 0] = cs * ct
    d[2, 0, 1] = -ss * st * sf - cs * cf
    d[2, 1, 1] = cs * st * sf - ss * cf
    d[2, 0, 2] = -ss * st * cf + cs * sf
    d[2, 1, 2] = cs * st * cf + ss * sf
    return R, d


@njit(cache=True)
def _w_matrix(phi, theta, like):
    """W(phi, theta) (3,3) of eq. (1): body rates = W d(eta)/dt."""
    sf, cf = np.sin(phi), np.cos(phi)
    st, ct = np.sin(theta), np.cos(theta)
    W = np.zeros((3, 3), like.dtype)
    W[0, 0] = 1.0
    W[0, 2] = -st
    W[1, 1] = cf
    W[1, 2] = sf * ct
    W[2, 1] = -sf
    W[2, 2] = cf * ct
    return W


@njit(cache=True)
def _w_dot(phi, theta, dphi, dtheta, like):
    """dW/dt (3,3)."""
    sf, cf = np.sin(phi), np.cos(phi)
    st, ct = np.sin(theta), np.cos(theta)
    Wd = np.zeros((3, 3), like.dtype)
    Wd[0, 2] = -ct * dtheta
    Wd[1, 1] = -sf * dphi
    Wd[1, 2] = cf * ct * dphi - sf * st * dtheta
    Wd[2, 1] = -cf * dphi
    Wd[2, 2] = -sf * ct * dphi - cf * st * dtheta
    return Wd


@njit(cache=True)
def _add_mass(M, o, p, r_a, r_b, W):
    """Add quad block o's cable and attitude terms to M (13,13) in place."""
    mq, lr = p[_P_MQ], p[_P_LR]
    for i in range(3):
        M[i, o] = M[o, i] = mq * lr * r_a[i]
        M[i, o + 1] = M[o + 1, i] = mq * lr * r_b[i]
    M[o, o] = mq * lr * lr * _dot(r_a, r_a)
    M[o + 1, o + 1] = mq * lr * lr * _dot(r_b, r_b)
    M[o, o + 1] = M[o + 1, o] = mq * lr * lr * _dot(r_a, r_b)
    inertia = (p[_P_IXX], p[_P_IYY], p[_P_IZZ])
    for i in range(3):
        for j in range(i, 3):
            s = 0.0
            for m in range(3):
                s += W[m, i] * inertia[m] * W[m, j]
            M[o + 2 + i, o + 2 + j] = M[o + 2 + j, o + 2 + i] = s


@njit(cache=True)
def _add_forces(Q, u, k, o, p, r_a, r_b, R, dR):
    """Add quad k's rotor generalized forces (virtual work, forces held fixed) to Q (13,).

    Rotor j sits at xi_Q + L_Q s_j with s_j = E1, E2, -E1, -E2 (eq. 5); its world
    force is kF w^2 e3 plus the in-plane kM w^2 (e2, e1, -e2, -e1) of eq. (4).
    d xi_j / d q: identity on the payload position, L_r rho_a / L_r rho_b on the
    cable angles, L_Q dR/d eta_i s_j on the Euler angles.
    """
    kf, km, lq, lr = p[_P_KF], p[_P_KM], p[_P_LQ], p[_P_LR]
    for j in range(4):
        w2 = u[4 * k + j] * u[4 * k + j]
        arm_col = j % 2  # s_j along E1 (j = 0, 2) or E2 (j = 1, 3)
        hor_col = 1 - arm_col  # in-plane force along E2 (j = 0, 2) or E1 (j = 1, 3)
        sign = 1.0 if j < 2 else -1.0
        F0 = kf * w2 * R[0, 2] + sign * km * w2 * R[0, hor_col]
        F1 = kf * w2 * R[1, 2] + sign * km * w2 * R[1, hor_col]
        F2 = kf * w2 * R[2, 2] + sign * km * w2 * R[2, hor_col]
        Q[0] += F0
        Q[1] += F1
        Q[2] += F2
        Q[o] += lr * (r_a[0] * F0 + r_a[1] * F1 + r_a[2] * F2)
        Q[o + 1] += lr * (r_b[0] * F0 + r_b[1] * F1 + r_b[2] * F2)
        for i in range(3):
            Q[o + 2 + i] += (
                sign
                * lq
                * (dR[i, 0, arm_col] * F0 + dR[i, 1, arm_col] * F1 + dR[i, 2, arm_col] * F2)
            )


@njit(cache=True)
def _add_bias(b, qd, o, p, r_a, r_b, r_aa, r_ab, r_bb, W, Wd):
    """Add quad block o's velocity-product and gravity terms to b (13,)."""
    mq, lr, g = p[_P_MQ], p[_P_LR], p[_P_G]
    da, db = qd[o], qd[o + 1]
    acc = lr * (r_aa * da * da + 2.0 * r_ab * da * db + r_bb * db * db)
    for i in range(3):
        b[i] += mq * acc[i]
    b[o] += mq * lr * _dot(r_a, acc) + mq * g * lr * r_a[2]
    b[o + 1] += mq * lr * _dot(r_b, acc) + mq * g * lr * r_b[2]
    inertia = np.array([p[_P_IXX], p[_P_IYY], p[_P_IZZ]])
    eta_d = qd[o + 2 : o + 5]
    omega = _matvec(W, eta_d)
    h = inertia * _matvec(Wd, eta_d) + _cross(omega, inertia * omega)
    for i in range(3):
        b[o + 2 + i] += W[0, i] * h[0] + W[1, i] * h[1] + W[2, i] * h[2]


@njit(cache=True)
def _mass_matrix(q, p):
    M = np.zeros((N_Q, N_Q), q.dtype)
    for i in range(3):
        M[i, i] = p[_P_MP] + 2.0 * p[_P_MQ]
    for o in QUAD_Q_OFFSET:
        rho, r_a, r_b, r_aa, r_ab, r_bb = _cable(q[o], q[o + 1], q)
        _add_mass(M, o, p, r_a, r_b, _w_matrix(q[o + 2], q[o + 3], q))
    return M


@njit(cache=True)
def _generalized_forces(q, u, p):
    Q = np.zeros(N_Q, q.dtype)
    for k in range(2):
        o = QUAD_Q_OFFSET[k]
        rho, r_a, r_b, r_aa, r_ab, r_bb = _cable(q[o], q[o + 1], q)
        R, dR = _rotation_and_partials(q[o + 2], q[o + 3], q[o + 4], q)
        _add_forces(Q, u, k, o, p, r_a, r_b, R, dR)
    return Q


@njit(cache=True)
def _bias(q, qd, p):
    b = np.zeros(N_Q, q.dtype)
    b[2] = (p[_P_MP] + 2.0 * p[_P_MQ]) * p[_P_G]
    for o in QUAD_Q_OFFSET:
        rho, r_a, r_b, r_aa, r_ab, r_bb = _cable(q[o], q[o + 1], q)
        W = _w_matrix(q[o + 2], q[o + 3], q)
        Wd = _w_dot(q[o + 2], q[o + 3], qd[o + 2], qd[o + 3], q)
        _add_bias(b, qd, o, p, r_a, r_b, r_aa, r_ab, r_bb, W, Wd)
    return b


@njit(cache=True)
def _accelerations(q, qd, u, p):
    """qdd (13,): M, Q and bias assembled with each quad's geometry computed once."""
    M = np.zeros((N_Q, N_Q), q.dtype)
    f = np.zeros(N_Q, q.dtype)
    b = np.zeros(N_Q, q.dtype)
    for i in range(3):
        M[i, i] = p[_P_MP] + 2.0 * p[_P_MQ]
    b[2] = (p[_P_MP] + 2.0 * p[_P_MQ]) * p[_P_G]
    for k in range(2):
        o = QUAD_Q_OFFSET[k]
        rho, r_a, r_b, r_aa, r_ab, r_bb = _cable(q[o], q[o + 1], q)
        R, dR = _rotation_and_partials(q[o + 2], q[o + 3], q[o + 4], q)
        W = _w_matrix(q[o + 2], q[o + 3], q)
        Wd = _w_dot(q[o + 2], q[o + 3], qd[o + 2], qd[o + 3], q)
        _add_mass(M, o, p, r_a, r_b, W)
        _add_forces(f, u, k, o, p, r_a, r_b, R, dR)
        _add_bias(b, qd, o, p, r_a, r_b, r_aa, r_ab, r_bb, W, Wd)
    return _cholesky_solve(M, f - b)


@njit(cache=True)
def _matvec(A, v):
    """A (3,3) @ v (3,) without a BLAS call (tiny sizes)."""
    out = np.empty(3, A.dtype)
    for i in range(3):
        out[i] = A[i, 0] * v[0] + A[i, 1] * v[1] + A[i, 2] * v[2]
    return out


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _cross(a, b):
    return _v3(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0], a)


@njit(cache=True)
def _cholesky_solve(M, f):
    """Solve M y = f for symmetric positive definite M (n,n) by Cholesky, no LAPACK call."""
    n = f.shape[0]
    L = np.zeros((n, n), M.dtype)
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(n, f.dtype)
    for i in range(n):
        s = f[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * y[k]
        y[i] = s / L[i, i]
    return y


@njit(cache=True)
def _state_derivative(x, u, p):
    q = x[0::2].copy()
    qd = x[1::2].copy()
    qdd = _accelerations(q, qd, u, p)
    xd = np.empty(N_X, x.dtype)
    xd[0::2] = qd
    xd[1::2] = qdd
    return xd


@njit(cache=True)
def _energy(x, p):
    q = x[0::2].copy()
    qd = x[1::2].copy()
    M = _mass_matrix(q, p)
    kinetic = 0.5 * np.dot(qd, M @ qd)
    mq, lr, g = p[_P_MQ], p[_P_LR], p[_P_G]
    potential = (p[_P_MP] + 2.0 * mq) * g * q[2]
    for k in range(2):
        o = 3 + 5 * k
        potential += mq * g * lr * np.sin(q[o]) * np.cos(q[o + 1])
    return kinetic + potential


@njit(cache=True)
def _rk4_step(x, u, h, p):
    k1 = _state_derivative(x, u, p)
    k2 = _state_derivative(x + 0.5 * h * k1, u, p)
    k3 = _state_derivative(x + 0.5 * h * k2, u, p)
    k4 = _state_derivative(x + h * k3, u, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def _simulate(x0, u, h, steps, p):
    x = x0.copy()
    for _ in range(steps):
        x = _rk4_step(x, u, h, p)
    return x


@njit(cache=True)
def _quad_positions(x, p):
    out = np.empty((2, 3))
    for k in range(2):
        o = 3 + 5 * k
        rho = _cable(x[2 * o], x[2 * (o + 1)], x)[0]
        for i in range(3):
            out[k, i] = x[2 * i] + p[_P_LR] * rho[i]
    return out
