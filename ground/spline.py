"""The not-a-knot cubic spline through a flight's tick references, in numpy.

A flight summary takes the reference at each 50 Hz truth sample from the fc's 5 Hz ticks
(:func:`ground.summary.summarize`). ``scipy.interpolate`` does the same (its ``CubicSpline``,
``bc_type="not-a-knot"``, tests/test_spline.py compares the two to round-off), but importing it
costs 0.3-0.7 s of CPU, paid at the end of every ``fly`` and ``demo`` while the stack stops.
"""

from __future__ import annotations

import numpy as np


def not_a_knot_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """First derivatives (n, m) at the knots ``x`` (n,), strictly increasing, n >= 4, of the
    C2 cubic spline through ``y`` (n, m) whose third derivative is also continuous at the
    second and the second-to-last knot (not-a-knot)."""
    h = np.diff(x)[:, None]  # (n-1, 1)
    secant = np.diff(y, axis=0) / h  # (n-1, m)
    n = len(x)
    sub = np.zeros((n, 1))  # row i: sub[i] s[i-1] + diag[i] s[i] + sup[i] s[i+1] = rhs[i]
    diag = np.zeros((n, 1))
    sup = np.zeros((n, 1))
    rhs = np.zeros((n, y.shape[1]))
    # interior knots: the second derivative continuous
    sub[1:-1], diag[1:-1], sup[1:-1] = h[1:], 2.0 * (h[:-1] + h[1:]), h[:-1]
    rhs[1:-1] = 3.0 * (h[1:] * secant[:-1] + h[:-1] * secant[1:])
    # the ends: the third derivative continuous at the second and second-to-last knot
    span0, span1 = h[0] + h[1], h[-2] + h[-1]
    diag[0], sup[0] = h[1], span0
    rhs[0] = ((h[0] + 2.0 * span0) * h[1] * secant[0] + h[0] ** 2 * secant[1]) / span0
    sub[-1], diag[-1] = span1, h[-2]
    rhs[-1] = (h[-1] ** 2 * secant[-2] + (2.0 * span1 + h[-1]) * h[-2] * secant[-1]) / span1
    # tridiagonal elimination (the interior rows are diagonally dominant)
    for i in range(1, n):
        w = sub[i] / diag[i - 1]
        diag[i] = diag[i] - w * sup[i - 1]
        rhs[i] = rhs[i] - w * rhs[i - 1]
    s = np.empty_like(rhs)
    s[-1] = rhs[-1] / diag[-1]
    for i in range(n - 2, -1, -1):
        s[i] = (rhs[i] - sup[i] * s[i + 1]) / diag[i]
    return s


def not_a_knot_at(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The not-a-knot cubic spline through ``y`` (n, m) at knots ``x`` (n,), n >= 4, strictly
    increasing, evaluated at ``t`` (K,) within [x[0], x[-1]]: (K, m)."""
    x, y, t = np.asarray(x, float), np.asarray(y, float), np.asarray(t, float)
    s = not_a_knot_slopes(x, y)
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
    h = (x[i + 1] - x[i])[:, None]
    u = (t - x[i])[:, None]
    secant = (y[i + 1] - y[i]) / h
    c2 = (3.0 * secant - 2.0 * s[i] - s[i + 1]) / h
    c3 = (s[i] + s[i + 1] - 2.0 * secant) / h**2
    return y[i] + u * (s[i] + u * (c2 + u * c3))
