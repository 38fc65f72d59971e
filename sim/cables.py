"""Unilateral cable constraints between each quad's centre of mass and the payload (numba).

Cable k joins quad k (position p_k) and the payload (p_P): d_k = p_k - p_P, and the
constraint is |d_k| <= L_r. A taut cable pulls quad k by -lam_k d_k and the payload by
+lam_k d_k, with lam_k = tension / |d_k| >= 0 (N/m). Both the tension (acceleration level)
and the re-taut impulse (velocity level) come from the same 2x2 linear complementarity
problem  lam >= 0,  w = b - A lam <= 0,  lam . w = 0,  where A = J M^-1 J^T is the
(symmetric positive definite) effective inverse mass of the cables:
A_kk = |d_k|^2 (1/m_Q + 1/m_P),  A_12 = d_1 . d_2 / m_P.
Being a P-matrix problem, exactly one of the four active sets solves it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def cable_matrix(d, m_quad, m_payload, out):
    """Fill ``out`` (2,2) with A = J M^-1 J^T for cable vectors ``d`` (2,3), m."""
    inv_q = 1.0 / m_quad
    inv_p = 1.0 / m_payload
    for k in range(2):
        dd = d[k, 0] * d[k, 0] + d[k, 1] * d[k, 1] + d[k, 2] * d[k, 2]
        out[k, k] = dd * (inv_q + inv_p)
    cross = (d[0, 0] * d[1, 0] + d[0, 1] * d[1, 1] + d[0, 2] * d[1, 2]) * inv_p
    out[0, 1] = cross
    out[1, 0] = cross


@njit(cache=True)
def solve_lcp2(a, b, allowed, lam):
    """Solve the 2-cable LCP over the ``allowed`` (2,) cables into ``lam`` (2,).

    Cables not allowed (slack) carry nothing and impose nothing. Returns True if a
    complementary solution was found (always, for a positive definite ``a``).
    """
    lam[0] = 0.0
    lam[1] = 0.0
    if allowed[0] and allowed[1]:
        det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        l0 = (b[0] * a[1, 1] - a[0, 1] * b[1]) / det
        l1 = (a[0, 0] * b[1] - a[1, 0] * b[0]) / det
        if l0 >= 0.0 and l1 >= 0.0:
            lam[0] = l0
            lam[1] = l1
            return True
    for k in range(2):
        if not allowed[k]:
            continue
        j = 1 - k
        lk = b[k] / a[k, k]
        if lk >= 0.0 and (not allowed[j] or b[j] - a[j, k] * lk <= 0.0):
            lam[k] = lk
            return True
    return (not allowed[0] or b[0] <= 0.0) and (not allowed[1] or b[1] <= 0.0)


@njit(cache=True)
def retaut_impulse(x, taut, m_quad, m_payload, pos, vel, lam):
    """Apply the inelastic cable impulse in place to state ``x`` for the ``taut`` (2,) cables.

    ``pos``/``vel`` give the start index of the 3-vectors [quad 1, quad 2, payload] in x;
    ``lam`` (2,) receives the impulses / |d_k| (N s/m). Removes every separating rate d_k . d_k' > 0 of a taut cable (plastic impact) with
    impulses lam_k d_k >= 0 equal and opposite on quad and payload: linear momentum is
    unchanged and the kinetic energy drops by lam^T A lam / 2 >= 0. Cables whose impulse
    would have to push are left to go slack (complementarity).
    """
    d = np.empty((2, 3))
    a = np.empty((2, 2))
    b = np.empty(2)
    for k in range(2):
        rate = 0.0
        for i in range(3):
            d[k, i] = x[pos[k] + i] - x[pos[2] + i]
            rate += d[k, i] * (x[vel[k] + i] - x[vel[2] + i])
        b[k] = rate
    cable_matrix(d, m_quad, m_payload, a)
    solve_lcp2(a, b, taut, lam)
    for k in range(2):
        for i in range(3):
            impulse = lam[k] * d[k, i]
            x[vel[k] + i] -= impulse / m_quad
            x[vel[2] + i] += impulse / m_payload
