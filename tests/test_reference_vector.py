"""flight/reference.py: one call with an array of times gives, row for row and bit for bit,
what one call per time gives, and the interpolation keeps its closed-form properties."""

from __future__ import annotations

import numpy as np
import pytest

from flight.reference import GotoReference, HoldReference, MissionReference, Shifted

RNG = np.random.default_rng(11)


def mission(n=7):
    t = np.cumsum(RNG.uniform(0.3, 1.5, n)) - 0.4
    t -= t[0]
    return MissionReference(t, RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3)))


def references():
    return {
        "mission": mission(),
        "one_waypoint": MissionReference([0.0], [[1.0, 2.0, 3.0]], [[0.5, 0.0, 0.0]]),
        "hold": HoldReference([0.3, -0.2, 1.0]),
        "goto": GotoReference([0.0, 0.0, 0.0], [1.0, -2.0, 0.5], 0.5),
    }


@pytest.mark.parametrize("name", list(references()))
def test_array_call_equals_scalar_calls_bit_for_bit(name):
    ref = references()[name]
    times = np.concatenate([[-1.0, 0.0], RNG.uniform(-0.5, 12.0, 40), [1e6]])
    pos, vel = ref.sample(times)
    assert pos.shape == vel.shape == (len(times), 3)
    for k, t in enumerate(times):
        p, v = ref.sample(t)
        assert p.shape == v.shape == (3,)
        np.testing.assert_array_equal(pos[k], p)
        np.testing.assert_array_equal(vel[k], v)
    p, v = ref.sample(float(times[3]))  # a Python float too
    np.testing.assert_array_equal(p, pos[3])


def test_times_all_inside_the_mission_equal_scalar_calls_bit_for_bit():
    ref = mission()
    times = np.linspace(0.05, ref.duration_s - 0.05, 11)  # a horizon inside: no masks
    pos, vel = ref.sample(times)
    for k, t in enumerate(times):
        p, v = ref.sample(t)
        np.testing.assert_array_equal(pos[k], p)
        np.testing.assert_array_equal(vel[k], v)


def test_mission_hits_its_waypoints_and_holds_after_the_end():
    ref = mission()
    pos, vel = ref.sample(ref.times_s[:-1])
    np.testing.assert_allclose(pos, ref.positions_m[:-1], atol=1e-12)
    np.testing.assert_allclose(vel, ref.velocities_m_s[:-1], atol=1e-12)
    pos, vel = ref.sample(np.array([ref.duration_s, ref.duration_s + 5.0]))
    np.testing.assert_array_equal(pos, np.tile(ref.positions_m[-1], (2, 1)))
    np.testing.assert_array_equal(vel, np.zeros((2, 3)))
    # velocity is the derivative of position (central difference between waypoints)
    t = np.linspace(0.05, ref.duration_s - 0.05, 50)
    h = 1e-6
    dp = (ref.sample(t + h)[0] - ref.sample(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(ref.sample(t)[1], dp, atol=1e-6)


def test_goto_is_rest_to_rest():
    ref = GotoReference([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], 1.0)
    pos, vel = ref.sample(np.array([0.0, ref.duration_s / 2, ref.duration_s, 99.0]))
    np.testing.assert_allclose(pos[:, 0], [0.0, 1.0, 2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(vel[[0, 2, 3]], 0.0, atol=1e-12)
    assert vel[1, 0] == pytest.approx(30 / 16 * 2.0 / ref.duration_s)  # peak of the quintic


def test_shifted_source_is_the_reference_on_its_own_clock():
    ref = mission()
    source = Shifted(ref, 100.0)
    assert source.takes_arrays
    t = 100.0 + np.array([0.0, 0.7, 3.1])
    pos, vel = source(t)
    for k in range(3):
        p, v = ref.sample(t[k] - 100.0)
        np.testing.assert_array_equal(pos[k], p)
        np.testing.assert_array_equal(vel[k], v)
        np.testing.assert_array_equal(source(t[k])[0], p)


def test_the_horizon_in_one_call_equals_the_horizon_point_by_point():
    from flight.horizon import reference_horizon

    trim_x = RNG.normal(size=26)
    for ref in references().values():
        source = Shifted(ref, 2.5)
        one_call = reference_horizon(source, 3.1, 10, 0.2, trim_x)
        per_point = reference_horizon(lambda t, s=source: s(t), 3.1, 10, 0.2, trim_x)
        np.testing.assert_array_equal(one_call, per_point)
        np.testing.assert_array_equal(one_call[:, 6:], np.tile(trim_x[6:], (11, 1)))
