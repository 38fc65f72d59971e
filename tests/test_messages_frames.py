"""z-up <-> NED and FLU <-> FRD conversions, checked against rotation matrices from scipy."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from messages import frames

RNG = np.random.default_rng(11)
T = frames.ZUP_TO_NED


def random_quats(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_the_mapping_is_a_proper_rotation_by_pi_about_x():
    np.testing.assert_array_equal(T @ T, np.eye(3))
    assert np.linalg.det(T) == 1.0
    np.testing.assert_array_equal(Rotation.from_rotvec([np.pi, 0, 0]).as_matrix().round(12), T)


def test_gravity_and_axes_map_as_documented():
    np.testing.assert_array_equal(frames.zup_to_ned([0, 0, -9.81]), [0, 0, 9.81])  # down is +D
    np.testing.assert_array_equal(frames.zup_to_ned([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(frames.flu_to_frd([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])


def test_vector_conversions_round_trip_to_1e12():
    v = RNG.normal(scale=100.0, size=(1000, 3))
    np.testing.assert_allclose(frames.ned_to_zup(frames.zup_to_ned(v)), v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frames.zup_to_ned(v), v @ T.T, rtol=0, atol=1e-12)


def test_quaternion_conversion_matches_T_R_T_and_round_trips():
    q = random_quats(500)
    q_ned = frames.quat_zup_to_ned(q)
    r_zup = Rotation.from_quat(frames.wxyz_to_xyzw(q)).as_matrix()
    r_ned = Rotation.from_quat(frames.wxyz_to_xyzw(q_ned)).as_matrix()
    np.testing.assert_allclose(r_ned, T @ r_zup @ T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frames.quat_ned_to_zup(q_ned), q, rtol=0, atol=1e-12)


def test_attitude_conversion_is_consistent_with_vector_conversion():
    # A body vector expressed in the world: R_zup b_flu, then mapped to NED, equals R_ned b_frd.
    q = random_quats(200)
    b_flu = RNG.normal(size=(200, 3))
    r_zup = Rotation.from_quat(frames.wxyz_to_xyzw(q))
    r_ned = Rotation.from_quat(frames.wxyz_to_xyzw(frames.quat_zup_to_ned(q)))
    lhs = frames.zup_to_ned(r_zup.apply(b_flu))
    np.testing.assert_allclose(lhs, r_ned.apply(frames.flu_to_frd(b_flu)), atol=1e-12)


def test_yaw_about_z_up_is_negative_yaw_about_down():
    psi = 0.3
    q = frames.xyzw_to_wxyz(Rotation.from_euler("z", psi).as_quat())
    yaw_ned = Rotation.from_quat(frames.wxyz_to_xyzw(frames.quat_zup_to_ned(q))).as_euler("ZYX")[0]
    assert abs(yaw_ned + psi) < 1e-12


def test_scalar_order_helpers_are_inverse_and_put_w_first():
    q = random_quats(10)
    np.testing.assert_array_equal(frames.xyzw_to_wxyz(frames.wxyz_to_xyzw(q)), q)
    identity = frames.xyzw_to_wxyz(Rotation.identity().as_quat())
    np.testing.assert_array_equal(identity, [1.0, 0.0, 0.0, 0.0])
