"""Newton-Euler equations of two rigid quads, a point-mass payload and two cables; RK4 (numba).

State and parameter layout: :mod:`sim.layout`. Per quad (body z = thrust axis), rotor i
sits at body +L e1, +L e2, -L e1, -L e2 and pushes kF w_i^2 along body z plus the
paper's in-plane force (eq. 4) kM w1^2 e2, kM w2^2 e1, -kM w3^2 e2, -kM w4^2 e1, so in
the body frame
    force  = [kM (w2^2 - w4^2), kM (w1^2 - w3^2), kF sum w_i^2]
    torque = [L kF (w2^2 - w4^2), L kF (w3^2 - w1^2), L kM (w1^2 - w2^2 + w3^2 - w4^2)].
Translation m a = R force + wind - m g e3 - lam_k d_k; rotation I w' = torque - w x I w;
quaternion q' = q (x) (0, w) / 2. Taut cables: lam from the LCP of :mod:`sim.cables` with
the Baumgarte-stabilized length condition C'' + a C' + b C = 0, C = (|d|^2 - Lr^2)/2.
A slack cable that reaches its length is located inside the step (regula falsi on the
re-integrated sub-step), then the inelastic impulse is applied and the step finished.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim import layout as L
from sim.cables import cable_matrix_entries, retaut_impulse, solve_lcp2
from sim.divergence import check

RETAUT_TOL_M = 1e-13  # event location: stop when the cable-length overshoot is below this
MAX_EVENTS_PER_STEP = 4


def parameters(plant, physics) -> np.ndarray:
    """The parameter vector (NP,) from sim.config.PlantParameters and the physics table."""
    p = np.zeros(L.NP)
    p[L.M_QUAD[0]], p[L.M_QUAD[1]] = plant.quad_mass
    p[L.M_PAYLOAD] = plant.payload_mass
    p[L.I_XX], p[L.I_YY], p[L.I_ZZ] = plant.inertia
    p[L.GRAVITY] = plant.gravity
    p[L.ARM] = plant.arm_length
    p[L.CABLE] = plant.cable_length
    p[L.K_F] = plant.thrust_coefficient
    p[L.K_M] = plant.horizontal_coefficient
    p[L.MOTOR_TAU] = physics.motor_time_constant_s
    p[L.DRIFT_VEL_GAIN] = physics.drift_velocity_gain_per_s
    p[L.DRIFT_POS_GAIN] = physics.drift_position_gain_per_s2
    return p


@njit(cache=True)
def derivative(x, cmd, p, ext, taut, dx, lam):
    """Write x' (NX,) into ``dx`` and the cable lam (2,) N/m into ``lam``.

    x: state; cmd (8,) rotor commands rad/s; p (NP,); ext (NE,) world forces N;
    taut (2,) bool: cables that may carry tension.
    """
    mp = p[L.M_PAYLOAD]
    g = p[L.GRAVITY]
    kf = p[L.K_F]
    km = p[L.K_M]
    arm = p[L.ARM]
    ixx = p[L.I_XX]
    iyy = p[L.I_YY]
    izz = p[L.I_ZZ]
    tau = p[L.MOTOR_TAU]
    for k in range(2):
        mq = p[L.M_QUAD[k]]
        q = L.QUAT[k]
        qw = x[q]
        qx = x[q + 1]
        qy = x[q + 2]
        qz = x[q + 3]
        s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
        r = L.ROTOR + 4 * k
        s1 = x[r] * x[r]
        s2 = x[r + 1] * x[r + 1]
        s3 = x[r + 2] * x[r + 2]
        s4 = x[r + 3] * x[r + 3]
        fx = km * (s2 - s4)
        fy = km * (s1 - s3)
        fz = kf * (s1 + s2 + s3 + s4)
        v = L.VEL[k]
        dx[v] = (
            (1.0 - s * (qy * qy + qz * qz)) * fx
            + s * (qx * qy - qw * qz) * fy
            + s * (qx * qz + qw * qy) * fz
            + ext[3 * k]
        ) / mq
        dx[v + 1] = (
            s * (qx * qy + qw * qz) * fx
            + (1.0 - s * (qx * qx + qz * qz)) * fy
            + s * (qy * qz - qw * qx) * fz
            + ext[3 * k + 1]
        ) / mq
        dx[v + 2] = (
            s * (qx * qz - qw * qy) * fx
            + s * (qy * qz + qw * qx) * fy
            + (1.0 - s * (qx * qx + qy * qy)) * fz
            + ext[3 * k + 2]
        ) / mq - g
        for i in range(3):
            dx[L.POS[k] + i] = x[v + i]
        w = L.RATE[k]
        wx = x[w]
        wy = x[w + 1]
        wz = x[w + 2]
        dx[w] = (arm * kf * (s2 - s4) - (wy * izz * wz - wz * iyy * wy)) / ixx
        dx[w + 1] = (arm * kf * (s3 - s1) - (wz * ixx * wx - wx * izz * wz)) / iyy
        dx[w + 2] = (arm * km * (s1 - s2 + s3 - s4) - (wx * iyy * wy - wy * ixx * wx)) / izz
        dx[q] = 0.5 * (-qx * wx - qy * wy - qz * wz)
        dx[q + 1] = 0.5 * (qw * wx + qy * wz - qz * wy)
        dx[q + 2] = 0.5 * (qw * wy + qz * wx - qx * wz)
        dx[q + 3] = 0.5 * (qw * wz + qx * wy - qy * wx)
        for i in range(4):
            dx[r + i] = (cmd[4 * k + i] - x[r + i]) / tau if tau > 0.0 else 0.0
    pp = L.POS[2]
    vp = L.VEL[2]
    for i in range(3):
        dx[pp + i] = x[vp + i]
        dx[vp + i] = ext[6 + i] / mp
    dx[vp + 2] -= g
    # Cable tensions: lam from the LCP on the stabilized length acceleration.
    d0x = x[L.POS[0]] - x[pp]
    d0y = x[L.POS[0] + 1] - x[pp + 1]
    d0z = x[L.POS[0] + 2] - x[pp + 2]
    d1x = x[L.POS[1]] - x[pp]
    d1y = x[L.POS[1] + 1] - x[pp + 1]
    d1z = x[L.POS[1] + 2] - x[pp + 2]
    b0 = _length_acceleration(x, dx, p, 0, d0x, d0y, d0z)
    b1 = _length_acceleration(x, dx, p, 1, d1x, d1y, d1z)
    mq0 = p[L.M_QUAD[0]]
    mq1 = p[L.M_QUAD[1]]
    a00, a01, a11 = cable_matrix_entries(d0x, d0y, d0z, d1x, d1y, d1z, mq0, mq1, mp)
    l0, l1 = solve_lcp2(a00, a01, a11, b0, b1, taut[0], taut[1])
    lam[0] = l0
    lam[1] = l1
    v0 = L.VEL[0]
    v1 = L.VEL[1]
    dx[v0] -= l0 * d0x / mq0
    dx[v0 + 1] -= l0 * d0y / mq0
    dx[v0 + 2] -= l0 * d0z / mq0
    dx[v1] -= l1 * d1x / mq1
    dx[v1 + 1] -= l1 * d1y / mq1
    dx[v1 + 2] -= l1 * d1z / mq1
    dx[vp] += (l0 * d0x + l1 * d1x) / mp
    dx[vp + 1] += (l0 * d0y + l1 * d1y) / mp
    dx[vp + 2] += (l0 * d0z + l1 * d1z) / mp


@njit(cache=True)
def _length_acceleration(x, dx, p, k, cx, cy, cz):
    """b_k for cable k with vector (cx, cy, cz): unconstrained C'' + Baumgarte, m^2/s^2."""
    vp = L.VEL[2]
    v = L.VEL[k]
    wx = x[v] - x[vp]
    wy = x[v + 1] - x[vp + 1]
    wz = x[v + 2] - x[vp + 2]
    acc = cx * (dx[v] - dx[vp]) + cy * (dx[v + 1] - dx[vp + 1]) + cz * (dx[v + 2] - dx[vp + 2])
    rate = cx * wx + cy * wy + cz * wz
    c = 0.5 * (cx * cx + cy * cy + cz * cz - p[L.CABLE] * p[L.CABLE])
    return acc + wx * wx + wy * wy + wz * wz + p[L.DRIFT_VEL_GAIN] * rate + p[L.DRIFT_POS_GAIN] * c


@njit(cache=True)
def rk4_step(x, cmd, p, ext, taut, h, out, wk, lam):
    """One classical RK4 step of length h from x into ``out``; wk (5, NX) scratch."""
    k1, k2, k3, k4, xt = wk[0], wk[1], wk[2], wk[3], wk[4]
    derivative(x, cmd, p, ext, taut, k1, lam)
    for i in range(L.NX):
        xt[i] = x[i] + 0.5 * h * k1[i]
    derivative(xt, cmd, p, ext, taut, k2, lam)
    for i in range(L.NX):
        xt[i] = x[i] + 0.5 * h * k2[i]
    derivative(xt, cmd, p, ext, taut, k3, lam)
    for i in range(L.NX):
        xt[i] = x[i] + h * k3[i]
    derivative(xt, cmd, p, ext, taut, k4, lam)
    for i in range(L.NX):
        out[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def cable_gap(x, k, length):
    """(|d_k| - Lr, d_k . d_k') for cable k of state x: overshoot m and separating rate."""
    dd = 0.0
    rate = 0.0
    for i in range(3):
        di = x[L.POS[k] + i] - x[L.POS[2] + i]
        dd += di * di
        rate += di * (x[L.VEL[k] + i] - x[L.VEL[2] + i])
    return math.sqrt(dd) - length, rate


@njit(cache=True)
def locate_retaut(x, cmd, p, ext, taut, k, h, gap_end, wk, lam, xs):
    """Fraction s in [0, 1] of the sub-step h at which slack cable k reaches its length."""
    gap_start, _ = cable_gap(x, k, p[L.CABLE])
    if gap_start >= 0.0:
        return 0.0
    sa, fa, sb, fb = 0.0, gap_start, 1.0, gap_end
    side = 0
    s = 1.0
    for _ in range(60):
        s = (sa * fb - sb * fa) / (fb - fa)
        rk4_step(x, cmd, p, ext, taut, s * h, xs, wk, lam)
        fs, _ = cable_gap(xs, k, p[L.CABLE])
        if abs(fs) < RETAUT_TOL_M or sb - sa < 1e-14:
            break
        if fs > 0.0:
            sb, fb = s, fs
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            sa, fa = s, fs
            if side == -1:
                fb *= 0.5
            side = -1
    return s


@njit(cache=True)
def normalize_quaternions(x):
    """Renormalize both quaternions of x in place."""
    for k in range(2):
        q = L.QUAT[k]
        n = math.sqrt(x[q] ** 2 + x[q + 1] ** 2 + x[q + 2] ** 2 + x[q + 3] ** 2)
        for i in range(4):
            x[q + i] /= n


@njit(cache=True)
def physics_step(x, cmd, p, ext, taut, h, wk, lam, xs, xb):
    """Advance x in place by one step h: cable mode changes, RK4, re-taut events."""
    derivative(x, cmd, p, ext, taut, wk[0], lam)
    for k in range(2):
        if taut[k] and lam[k] <= 0.0:
            taut[k] = False  # the constraint would have to push: the cable goes slack
    remaining = h
    events = 0
    while True:
        rk4_step(x, cmd, p, ext, taut, remaining, xb, wk, lam)
        first = -1
        s_first = 2.0
        if events < MAX_EVENTS_PER_STEP:
            for k in range(2):
                if taut[k]:
                    continue
                gap, rate = cable_gap(xb, k, p[L.CABLE])
                if gap > 0.0 and (rate > 0.0 or gap > 1e-9):
                    s = locate_retaut(x, cmd, p, ext, taut, k, remaining, gap, wk, lam, xs)
                    if s < s_first:
                        first, s_first = k, s
        if first < 0:
            x[:] = xb
            break
        if s_first > 0.0:
            rk4_step(x, cmd, p, ext, taut, s_first * remaining, xs, wk, lam)
            x[:] = xs
        taut[first] = True
        retaut_impulse(x, taut, p[L.M_QUAD[0]], p[L.M_QUAD[1]], p[L.M_PAYLOAD], L.POS, L.VEL, lam)
        events += 1
        remaining -= s_first * remaining
        if remaining <= 0.0:
            break
    normalize_quaternions(x)


@njit(cache=True)
def run(x, cmd, p, ext, taut, h, n_steps, lim, wk, lam, xs, xb):
    """Up to n_steps physics steps in place; stops at divergence.

    ext (m, NE): world forces per step (m = n_steps) or one row held for all (m = 1).
    Returns (steps taken, divergence code, value) with codes of :mod:`sim.divergence`.
    """
    for i in range(n_steps):
        e = ext[i] if ext.shape[0] > 1 else ext[0]
        physics_step(x, cmd, p, e, taut, h, wk, lam, xs, xb)
        code, value = check(x, lim)
        if code != 0:
            return i + 1, code, value
    return n_steps, 0, 0.0


@njit(cache=True)
def run_recorded(
    x, cmd, p, ext, taut, h, n_steps, lim, wk, lam, xs, xb,
    at_step, at_frac, out_x, out_dx, out_lam, out_taut, xc, tc, wk2, lam2, xs2, xb2,
):  # fmt: skip
    """:func:`run`, recording the state at given instants on the way (the physics of ``x``
    is exactly :func:`run`'s: every recording works on copies and its own scratch).

    Instant j lies in step ``at_step[j]`` (0-based in this call, non-decreasing) at the
    fraction ``at_frac[j]`` in (0, 1] of it: 1 = the state after that step; below 1 = a
    physics step of ``at_frac[j] * h`` from the state before it (cable events and all, the
    step's external force held), on copies ``xc``, ``tc``. Each record: the state into
    ``out_x[j]`` (NX,), its derivative into ``out_dx[j]``, the cable lam into ``out_lam[j]``
    and the taut flags into ``out_taut[j]``. Returns (steps taken, instants recorded,
    divergence code, value); at a divergence the records end with the step before it.
    """
    n_at = at_step.shape[0]
    j = 0
    for i in range(n_steps):
        e = ext[i] if ext.shape[0] > 1 else ext[0]
        while j < n_at and at_step[j] == i and at_frac[j] < 1.0:
            xc[:] = x
            tc[:] = taut
            physics_step(xc, cmd, p, e, tc, at_frac[j] * h, wk2, lam2, xs2, xb2)
            out_x[j] = xc
            derivative(xc, cmd, p, e, tc, out_dx[j], out_lam[j])
            out_taut[j] = tc
            j += 1
        physics_step(x, cmd, p, e, taut, h, wk, lam, xs, xb)
        code, value = check(x, lim)
        if code != 0:
            return i + 1, j, code, value
        while j < n_at and at_step[j] == i:
            out_x[j] = x
            derivative(x, cmd, p, e, taut, out_dx[j], out_lam[j])
            out_taut[j] = taut
            j += 1
    return n_steps, j, 0, 0.0
