"""ground.spline against scipy's CubicSpline (not-a-knot), the independent truth."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from ground.spline import not_a_knot_at


@pytest.mark.parametrize("n", [4, 5, 151, 3001])
@pytest.mark.parametrize("jitter", [0.0, 0.4])
def test_the_spline_is_scipys_not_a_knot_spline(n, jitter):
    rng = np.random.default_rng(n)
    x = np.cumsum(0.2 * (1.0 + jitter * rng.uniform(-1, 1, n)))  # 5 Hz ticks, uneven if jitter
    y = np.column_stack([np.sin(x), np.cos(2 * x), rng.normal(size=n)])
    t = np.concatenate([np.linspace(x[0], x[-1], 10 * n), x])  # every knot too
    want = CubicSpline(x, y, axis=0)(t)
    assert np.allclose(not_a_knot_at(t, x, y), want, rtol=0, atol=1e-12 * np.abs(y).max())


def test_a_cubic_is_reproduced_exactly():
    """Not-a-knot holds any cubic: its interpolant is the cubic itself."""
    x = np.array([0.0, 0.3, 0.5, 1.1, 1.4, 2.0])
    cubic = lambda t: 1.0 - 2.0 * t + 0.5 * t**2 - 0.7 * t**3  # noqa: E731
    t = np.linspace(0.0, 2.0, 41)
    got = not_a_knot_at(t, x, cubic(x)[:, None])
    assert np.allclose(got[:, 0], cubic(t), atol=1e-12)
