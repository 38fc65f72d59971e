"""Unilateral cable constraints between each quad's centre of mass and the payload (numba).

Cable k joins quad k (position p_k) and the payload (p_P): d_k = p_k - p_P, and the
constraint is |d_k| <= L_r. A taut cable pulls quad k by -lam_k d_k and the payload by
+lam_k d_k, with lam_k = tension / |d_k| >= 0 (N/m). Both the tension (acceleration level)
and the re-taut impulse (velocity level) come from the same 2x2 linear complementarity
problem  lam >= 0,  w = b - A lam <= 0,  lam . w = 0,  where A = J M^-1 J^T is the
(symmetric positive definite) effective inverse mass of the cables:
A_kk = |d_k|^2 (1/m_Qk + 1/m_P),  A_12 = d_1 . d_2 / m_P (quads of masses m_Q1, m_Q2).
Being a P-matrix problem, exactly one of the four active sets solves it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def cable_matrix_entries(d0x, d0y, d0z, d1x, d1y, d1z, m_quad1, m_quad2, m_payload):
    """(A_11, A_12, A_22) for cable vectors d_1, d_2 (m) and masses (kg)."""
    return (
        (d0x * d0x + d0y * d0y + d0z * d0z) * (1.0 / m_quad1 + 1.0 / m_payload),
        (d0x * d1x + d0y * d1y + d0z * d1z) / m_payload,
        (d1x * d1x + d1y * d1y + d1z * d1z) * (1.0 / m_quad2 + 1.0 / m_payload),
    )


@njit(cache=True)
def cable_matrix(d, m_quad1, m_quad2, m_payload):
    """A = J M^-1 J^T (2,2) for cable vectors ``d`` (2,3) m, masses kg."""
    a00, a01, a11 = cable_matrix_entries(
        d[0, 0], d[0, 1], d[0, 2], d[1, 0], d[1, 1], d[1, 2], m_quad1, m_quad2, m_payload
    )
    out = np.empty((2, 2))
    out[0, 0] = a00
    out[0, 1] = a01
    out[1, 0] = a01
    out[1, 1] = a11
    return out


@njit(cache=True)
def solve_lcp2(a00, a01, a11, b0, b1, allow0, allow1):
    """(lam0, lam1) of the 2-cable LCP with A = [[a00, a01], [a01, a11]], b = (b0, b1).

    Cables not allowed (slack) carry nothing and impose nothing. For a positive
    definite A exactly one active set is complementary; if rounding leaves none,
    (0, 0) is returned.
    """
    if allow0 and allow1:
        det = a00 * a11 - a01 * a01
        l0 = (b0 * a11 - a01 * b1) / det
        l1 = (a00 * b1 - a01 * b0) / det
        if l0 >= 0.0 and l1 >= 0.0:
            return l0, l1
    if allow0:
        l0 = b0 / a00
        if l0 >= 0.0 and (not allow1 or b1 - a01 * l0 <= 0.0):
            return l0, 0.0
    if allow1:
        l1 = b1 / a11
        if l1 >= 0.0 and (not allow0 or b0 - a01 * l1 <= 0.0):
            return 0.0, l1
    return 0.0, 0.0


@njit(cache=True)
def retaut_impulse(x, taut, m_quad1, m_quad2, m_payload, pos, vel, lam):
    """Apply the inelastic cable impulse in place to state ``x`` for the ``taut`` (2,) cables.

    ``pos``/``vel`` give the start index of the 3-vectors [quad 1, quad 2, payload] in x;
    ``lam`` (2,) receives the impulses / |d_k| (N s/m). Removes every separating rate d_k . d_k' > 0 of a taut cable (plastic impact) with
    impulses lam_k d_k >= 0 equal and opposite on quad and payload: linear momentum is
    unchanged and the kinetic energy drops by lam^T A lam / 2 >= 0. Cables whose impulse
    would have to push are left to go slack (complementarity).
    """
    d = np.empty((2, 3))
    b = np.empty(2)
    for k in range(2):
        rate = 0.0
        for i in range(3):
            d[k, i] = x[pos[k] + i] - x[pos[2] + i]
            rate += d[k, i] * (x[vel[k] + i] - x[vel[2] + i])
        b[k] = rate
    a = cable_matrix(d, m_quad1, m_quad2, m_payload)
    m_quad = (m_quad1, m_quad2)
    lam[0], lam[1] = solve_lcp2(a[0, 0], a[0, 1], a[1, 1], b[0], b[1], taut[0], taut[1])
    for k in range(2):
        for i in range(3):
            impulse = lam[k] * d[k, i]
            x[vel[k] + i] -= impulse / m_quad[k]
            x[vel[2] + i] += impulse / m_payload
