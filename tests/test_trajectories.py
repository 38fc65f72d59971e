"""Reference trajectories: closed forms, velocities consistent with positions, blend-in continuity."""

from __future__ import annotations

import numpy as np
import pytest

from ground.trajectories import Blended, Figure8, Hold, Line, Spiral, Waypoints, clip_to_bounds

TRAJECTORIES = [
    Spiral(),
    Spiral(radius_m=0.5, period_s=15.0, climb_m_s=0.2, duration_s=10.0, center_m=(1, 2, 3)),
    Figure8(),
    Line((0, 0, 0), (1, -2, 0.5), speed_m_s=0.3),
    Waypoints((0.0, 1.0, 3.0), ((0, 0, 0), (1, 0, 0), (1, 1, 1))),
    Blended(Spiral(), (0.0, 0.0, 0.0)),
    Blended(Figure8(), (0.3, -0.2, 0.1), blend_s=2.0),
]


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=lambda t: type(t).__name__)
def test_velocity_is_the_derivative_of_position(traj):
    t = np.linspace(0.013, traj.duration_s - 0.013, 257)
    h = 1e-6
    p_plus, _ = traj.sample(t + h)
    p_minus, _ = traj.sample(t - h)
    _, v = traj.sample(t)
    fd = (p_plus - p_minus) / (2 * h)
    if isinstance(traj, Waypoints):  # kinks at the waypoints
        keep = np.min(np.abs(t[:, None] - np.asarray(traj.times_s)[None]), axis=1) > 1e-3
        fd, v = fd[keep], v[keep]
    np.testing.assert_allclose(v, fd, atol=1e-6)


def test_spiral_closed_form():
    s = Spiral()
    p0, v0 = s.sample(0.0)
    np.testing.assert_allclose(p0, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(v0, [0, 2 * np.pi / 20, 0.1], atol=1e-15)
    p, _ = s.sample(5.0)  # a quarter period
    np.testing.assert_allclose(p, [0, 1, 0.5], atol=1e-12)


def test_figure8_closed_form_and_end_hold():
    f = Figure8()
    p, _ = f.sample(2.5)
    np.testing.assert_allclose(p, [np.sin(np.pi / 4), 0.5, 0], atol=1e-12)
    p_end, v_end = f.sample(f.duration_s + 3.0)
    np.testing.assert_allclose(p_end, f.sample(f.duration_s)[0])
    np.testing.assert_array_equal(v_end, 0.0)


def test_blend_starts_at_start_and_joins_after_blend():
    inner = Spiral()
    b = Blended(inner, (0.0, 0.0, 0.0), blend_s=5.0)
    p0, v0 = b.sample(0.0)
    np.testing.assert_allclose(p0, 0.0, atol=1e-15)
    np.testing.assert_allclose(v0, inner.sample(0.0)[1])
    for t in (5.0, 7.5, 29.0):
        np.testing.assert_allclose(b.sample(t)[0], inner.sample(t)[0], atol=1e-12)
        np.testing.assert_allclose(b.sample(t)[1], inner.sample(t)[1], atol=1e-12)


def test_line_and_hold():
    line = Line((0, 0, 0), (3, 4, 0), speed_m_s=1.0)
    assert line.duration_s == pytest.approx(5.0)
    np.testing.assert_allclose(line.sample(2.5)[0], [1.5, 2.0, 0.0])
    hold = Hold((1.0, 2.0, 3.0), duration_s=4.0)
    p, v = hold.sample(np.array([0.0, 10.0]))
    assert p.shape == (2, 3) and np.all(v == 0) and np.all(p == [1, 2, 3])


def test_clip_to_bounds_clips_only_x():
    pts = np.array([[-1.0, -1.0, -1.0], [0.2, 0.0, 0.0]])
    out = clip_to_bounds(pts, -0.5)
    np.testing.assert_array_equal(out, [[-0.5, -1.0, -1.0], [0.2, 0.0, 0.0]])
    assert pts[0, 0] == -1.0
