"""flight/ekf.py against the simulator's plant (the second model): convergence from a wrong
start, measurements applied at their own time stamps, gating, dropouts, the IMU biases, the
accelerometer's Jacobian and the payload without its marker."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.vehicle import load_vehicle
from flight import ekf_kernels as kernels
from flight.config import load_controller_config
from flight.ekf import CableEkf
from flight.estimator import state_of
from flight.linearize import discrete_model
from flight.model import PaperModel, pack_params
from messages.dialect import mavlink as mav
from sim.config import load_sim_config
from sim.plant import Plant
from sim.sensors import rotate_to_body

IMU_US = 2000
PAYLOAD, CABLES, ATTITUDES = [0, 2, 4], [6, 8, 16, 18], [10, 12, 14, 20, 22, 24]


@pytest.fixture(scope="module")
def parts():
    vehicle = load_vehicle()
    dm = discrete_model(vehicle, 0.2)
    return vehicle, dm, PaperModel(vehicle), load_controller_config().estimator


def truth(plant: Plant) -> np.ndarray:
    s = plant.state()
    return state_of(s)


class Hover:
    """The plant near trim rotor speeds (open loop, seconds only), sampled exactly: gyro every
    IMU period, mocap every 10 ms (optionally with a gyro bias and mocap noise)."""

    def __init__(self, parts, settings=None, gyro_bias=None, accel_bias=None, gust_n=0.0):
        vehicle, dm, model, est = parts
        sim = load_sim_config()
        gusts = dataclasses.replace(sim.disturbances, gust_force_std_n=gust_n)
        self.plant = Plant(vehicle, dataclasses.replace(sim, disturbances=gusts))
        # trim with a small asymmetric offset: the vehicle moves (tilts, swings, drifts)
        wobble = np.array([1.0, -1.0, 1.0, -1.0, 0.5, 0.5, -0.5, -0.5]) * 1e-4
        self.u = self.plant.trim_rotor_speeds * (1.0 + wobble)
        self.ekf = CableEkf(settings or est, model, dm, IMU_US, vehicle.cable_length)
        self.bias = np.zeros((2, 3)) if gyro_bias is None else np.asarray(gyro_bias, float)
        self.accel_bias = np.zeros((2, 3)) if accel_bias is None else np.asarray(accel_bias, float)

    def frame(self, offset=None):
        s = self.plant.state()
        pos = np.vstack([s.quad_pos, s.payload_pos[None]])
        if offset is not None:
            pos[2] += offset
        return round(s.time_s * 1e6), pos, s.quad_q.copy(), [True, True, True]

    def run(self, seconds: float, mocap: bool = True, deliver_after_steps: int = 0):
        """Fly ``seconds``; mocap frames (at 10 ms) delivered ``deliver_after_steps`` IMU
        steps after their capture."""
        queue = []
        for _ in range(round(seconds * 1e6 / IMU_US)):
            self.plant.set_rotor_speeds(self.u)
            self.plant.advance(IMU_US * 1e-6)
            s = self.plant.state()
            t_us = round(s.time_s * 1e6)
            force = specific_force(s)
            for q in range(2):
                self.ekf.add_imu(
                    t_us, q, s.quad_rates[q] + self.bias[q], force[q] + self.accel_bias[q]
                )
            if mocap and t_us % 10_000 == 0:
                queue.append((t_us, self.frame()))
            while queue and queue[0][0] <= t_us - deliver_after_steps * IMU_US:
                self.ekf.add_mocap(*queue.pop(0)[1])
            est = self.ekf.advance_to(t_us)
        return est


def specific_force(s) -> np.ndarray:
    """The plant's accelerometers, noise-free (2, 3) m/s^2 body FLU: R^T (a + g e_z)."""
    g = load_vehicle().gravity
    return np.array([rotate_to_body(s.quad_q[k], s.quad_acc[k] + [0, 0, g]) for k in range(2)])


def start(h: Hover, offset=None):
    h.ekf.add_command(0, h.u)
    h.ekf.add_mocap(*h.frame(offset))
    assert h.ekf.initialized


def test_converges_from_a_wrong_start(parts):
    h = Hover(parts)
    start(h, offset=np.array([0.03, -0.02, 0.02]))  # the payload marker 4 cm off at the start
    first = h.ekf.advance_to(0)
    assert np.linalg.norm(first.x[PAYLOAD] - truth(h.plant)[PAYLOAD]) > 0.03
    est = h.run(1.0)
    err = est.x - truth(h.plant)
    assert np.linalg.norm(err[PAYLOAD]) < 1e-3
    assert np.max(np.abs(err[CABLES])) < math.radians(0.1)
    assert np.max(np.abs(err[ATTITUDES])) < math.radians(0.05)
    assert np.all(np.abs(err) < 5.0 * est.std + 1e-6)  # within its own covariance


def test_a_late_frame_is_fused_at_its_own_time(parts):
    """The same frame delivered five IMU steps after its capture gives the posterior of an
    on-time delivery (the filter rewinds to the capture and re-runs the steps), to round-off;
    a stream of 8 ms-late frames tracks as well as an on-time one."""
    x1, x2 = Hover(parts), Hover(parts)
    for h in (x1, x2):
        start(h)
        h.run(0.1, mocap=False)
    frame = x1.frame()
    t0 = frame[0]
    x1.ekf.add_mocap(*frame)
    e1 = x1.ekf.advance_to(t0 + 5 * IMU_US)
    x2.ekf.advance_to(t0 + 5 * IMU_US)
    x2.ekf.add_mocap(*frame)
    e2 = x2.ekf.advance_to(t0 + 5 * IMU_US)
    assert e2.time_us == e1.time_us
    assert np.allclose(e1.x, e2.x, rtol=0, atol=1e-12)
    assert np.allclose(e1.std, e2.std, rtol=0, atol=1e-12)
    late = Hover(parts)
    start(late)
    est = late.run(1.0, deliver_after_steps=4)
    assert late.ekf.late == 0
    assert np.linalg.norm((est.x - truth(late.plant))[PAYLOAD]) < 1e-3


def test_an_outlier_fails_the_gate_and_leaves_the_estimate(parts):
    h = Hover(parts)
    start(h)
    before = h.run(0.5)
    h.ekf.take_flags()
    t_us, pos, q, vis = h.frame()
    pos[2] += np.array([0.05, 0.0, 0.0])  # the payload marker 5 cm off: a reflection
    h.ekf.add_mocap(t_us, pos, q, vis)
    after = h.ekf.advance_to(t_us)
    assert h.ekf.rejected >= 1
    assert after.flags & mav.TANDEM_ESTIMATOR_REJECTED
    assert after.innovation_ratio > 1.0
    assert np.linalg.norm(after.x[PAYLOAD] - truth(h.plant)[PAYLOAD]) < 1e-3
    assert before.time_us <= after.time_us


def test_a_dropout_is_flagged_and_the_estimate_carries_on(parts):
    h = Hover(parts)
    start(h)
    h.run(0.5)
    h.ekf.take_flags()
    est = h.run(0.5, mocap=False)  # 0.5 s without motion capture: IMU and model only
    assert est.flags & mav.TANDEM_ESTIMATOR_MOCAP_LOST
    err = est.x - truth(h.plant)
    assert np.linalg.norm(err[PAYLOAD]) < 0.02
    assert est.std[0] > 1e-3  # it knows it is less sure
    h.run(0.2)
    h.ekf.take_flags()
    back = h.run(0.05)
    assert not back.flags & mav.TANDEM_ESTIMATOR_MOCAP_LOST
    assert np.linalg.norm((back.x - truth(h.plant))[PAYLOAD]) < 1e-3


def test_the_gyro_bias_is_estimated(parts):
    bias = np.array([[0.008, -0.006, 0.004], [-0.005, 0.009, -0.007]])  # ~0.5 deg/s
    h = Hover(parts, gyro_bias=bias)
    start(h)
    est = h.run(3.0)
    assert np.max(np.abs(est.gyro_bias - bias.reshape(6))) < 1.5e-3
    assert np.max(np.abs((est.x - truth(h.plant))[ATTITUDES])) < math.radians(0.05)


def test_a_frame_before_the_history_is_counted_not_fused(parts):
    vehicle, dm, model, est = parts
    settings = dataclasses.replace(est, history_s=0.02)
    h = Hover(parts, settings=settings)
    start(h)
    old = h.frame()
    h.run(0.1)
    h.ekf.add_mocap(*old)
    assert h.ekf.late == 1


def test_the_accelerometer_jacobian_matches_finite_differences(parts):
    """kernels.accel_jacobian (the accelerations' Jacobian at the state) against the fc's
    linear model at trim and against central differences of PaperModel off trim; H of
    kernels.accel_model against central differences of its prediction, at a state off trim
    (cables, attitudes, rates, biases, disturbance all nonzero)."""
    vehicle, dm, model, _ = parts
    p = pack_params(vehicle)
    rng = np.random.default_rng(4)
    u_trim = np.asarray(dm.trim.u, float)
    eps = 1e-6

    def qdd(x, u):
        return model.accelerations(x[0::2], x[1::2], u)

    for spread, u in ((0.0, u_trim), (0.1, u_trim * (1.0 + rng.normal(0.0, 0.01, 8)))):
        z = np.zeros(kernels.N_Z)
        z[: kernels.N_X] = dm.trim.x + rng.normal(0.0, spread, kernels.N_X)
        z[kernels.B0 :] = rng.normal(0.0, 0.2, kernels.N_Z - kernels.B0)
        dqdd = kernels.accel_jacobian(z, u, p)
        numeric = np.array(
            [(qdd(z[:26] + e, u) - qdd(z[:26] - e, u)) / (2 * eps) for e in np.eye(26) * eps]
        ).T
        assert np.allclose(dqdd, numeric, rtol=0, atol=1e-6)
        if spread == 0.0:
            assert np.allclose(dqdd, dm.Ac[1::2, :], rtol=0, atol=1e-6)
        else:
            assert np.max(np.abs(dqdd - dm.Ac[1::2, :])) > 0.1  # off trim it differs
        pred, H = kernels.accel_model(z, u, p, dqdd)
        numeric = np.array(
            [
                (
                    kernels.accel_model(z + e, u, p, dqdd)[0]
                    - kernels.accel_model(z - e, u, p, dqdd)[0]
                )
                / (2 * eps)
                for e in np.eye(kernels.N_Z) * eps
            ]
        ).T
        assert np.max(np.abs(H - numeric)) < 1e-6
        assert np.max(np.abs(H)) > 1.0


def test_the_accelerometer_bias_is_estimated(parts):
    """A bias that appears after the start (the first samples align the biases) is taken up
    by the fused accelerometer (fused with the marker too here), the payload stays put."""
    vehicle, dm, model, est = parts
    h = Hover(parts, settings=dataclasses.replace(est, accelerometer_with_marker=True))
    start(h)
    h.run(0.1)
    bias = np.array([[0.15, -0.2, 0.1], [-0.1, 0.18, -0.2]])  # m/s^2, the turn-on spread
    h.accel_bias = bias
    est_after = h.run(3.0)
    assert np.max(np.abs(est_after.accel_bias - bias.reshape(6))) < 0.02
    assert np.linalg.norm((est_after.x - truth(h.plant))[PAYLOAD]) < 1e-3
    off = Hover(parts)  # shipped: with the marker the accelerometer is not fused
    start(off)
    off.run(0.1)
    off.accel_bias = bias
    assert np.max(np.abs(off.run(0.5).accel_bias)) < 1e-6  # aligned at zero, then left


def swinging(parts, settings=None) -> Hover:
    """A Hover whose payload swings about the line between the quads (0.15 m/s across it,
    ~5 cm amplitude: the mode the quads' poses see only through the cable dynamics), with
    the payload marker hidden; the filter starts from the payload hanging at trim."""
    h = Hover(parts, settings=settings)
    s = h.plant.state()
    across = np.cross(s.quad_pos[1] - s.quad_pos[0], [0.0, 0.0, 1.0])
    h.plant.set_state(
        dataclasses.replace(
            s,
            payload_vel=0.15 * across / np.linalg.norm(across),
            rotor_speed=h.u,
        )
    )
    frame = h.frame

    def no_marker(offset=None):
        t_us, pos, q, _ = frame(offset)
        return t_us, pos, q, [True, True, False]

    h.frame = no_marker
    start(h)
    return h


def test_without_the_marker_the_accelerometer_finds_the_payload(parts):
    """No payload marker, the payload swinging: 1.5 s on, the accelerometers put it within
    the 10 mm target (bench/estimation.py); without them (their noise set huge) the swing
    is still off by several times that."""
    vehicle, dm, model, est = parts
    errors = []
    for settings in (est, dataclasses.replace(est, accelerometer_noise_density=1e3)):
        h = swinging(parts, settings)
        h.run(1.0)
        worst = 0.0
        for _ in range(5):
            e = h.run(0.1)
            worst = max(worst, float(np.linalg.norm((e.x - truth(h.plant))[PAYLOAD])))
        errors.append(worst)
    assert errors[0] < 5e-3, errors
    assert errors[1] > 2 * errors[0], errors


def test_the_accelerometer_reads_gravity_in_body_axes_at_trim(parts):
    """At trim every quad is at rest: kernels.accel_model's specific force is the closed form
    ``R(phi, theta, psi)^T g e_z + b_a`` (scipy's ZYX rotation, not the model's), about g in
    magnitude with the tilt that balances the cable; a constant disturbance a on the payload
    coordinates (the cables stay at rest) moves both quads by a: ``R^T (a + g e_z) + b_a``."""
    vehicle, dm, model, _ = parts
    p = pack_params(vehicle)
    x, u = np.asarray(dm.trim.x, float), np.asarray(dm.trim.u, float)
    dqdd = np.ascontiguousarray(dm.Ac[1::2, :])
    bias = np.array([0.1, -0.2, 0.05, -0.15, 0.12, 0.2])  # m/s^2
    a = np.array([0.3, -0.4, 0.5])  # m/s^2 on the payload's coordinates
    for d_payload in (np.zeros(3), a):
        z = np.zeros(kernels.N_Z)
        z[: kernels.N_X] = x
        z[kernels.A0 : kernels.D0] = bias
        z[kernels.D0 : kernels.D0 + 3] = d_payload
        pred, _ = kernels.accel_model(z, u, p, dqdd)
        for k, e in enumerate(kernels.EULER):
            R = Rotation.from_euler("ZYX", [x[e + 4], x[e + 2], x[e]]).as_matrix()
            expected = R.T @ (d_payload + [0.0, 0.0, vehicle.gravity]) + bias[3 * k : 3 * k + 3]
            assert np.allclose(pred[3 * k : 3 * k + 3], expected, rtol=0, atol=1e-6)
    tilt = [math.hypot(x[e], x[e + 2]) for e in kernels.EULER]
    assert min(tilt) > math.radians(1.0)  # the quads lean against the cable: a real test


def knocked(parts, settings=None) -> tuple[Hover, int]:
    """A Hover knocked at 0.3 s: the payload's velocity changed by 0.5 m/s sideways at once
    (an unmodelled push the disturbance states cannot follow); (the Hover, flags since)."""
    h = Hover(parts, settings=settings)
    start(h)
    h.run(0.3)
    s = h.plant.state()
    h.plant.set_state(
        dataclasses.replace(s, payload_vel=s.payload_vel + [0.0, 0.5, 0.0], rotor_speed=h.u)
    )
    flags = 0
    for _ in range(10):
        h.ekf.take_flags()
        flags |= h.run(0.05).flags
    return h, flags


def test_a_body_gated_out_too_long_resets_the_covariance(parts):
    """A knock on the payload runs its marker out of the gate, and the quads' poses hold the
    estimate there (without the reset the marker stays rejected); gated out for
    gate_reset_s, the covariance is reset and the estimate is back on the truth. A single
    outlier (above) resets nothing."""
    vehicle, dm, model, est = parts
    stuck, _ = knocked(parts, dataclasses.replace(est, gate_reset_s=100.0))
    assert stuck.ekf.resets == 0 and stuck.ekf.rejected > 20
    h, flags = knocked(parts)
    assert h.ekf.resets >= 1 and flags & mav.TANDEM_ESTIMATOR_RESET
    last = h.run(0.1)
    assert np.linalg.norm((last.x - truth(h.plant))[PAYLOAD]) < 1e-3
    single = Hover(parts)
    start(single)
    single.run(0.3)
    t_us, pos, q, vis = single.frame()
    pos[2] += np.array([0.05, 0.0, 0.0])
    single.ekf.add_mocap(t_us, pos, q, vis)
    single.run(0.3)
    assert single.ekf.rejected >= 1 and single.ekf.resets == 0


def test_the_disturbance_walk_adapts_to_gusts(parts):
    """Calm, the disturbance's walk stays as configured (the filter is the walk-held one, bit
    for bit); in 0.2 N gusts (the robustness table's row: 1 m/s^2 on the 0.2 kg payload,
    changing within a second) the mocap's innovations run high and the walk grows; with
    disturbance_random_walk_max = the walk it cannot. (What it buys is measured closed loop:
    bench/ekf_offline.py, docs/estimation.md. Since the 0.05 s gate reset the innovations
    stay lower and the walk grows less: x1.23 in these 2 s, x2-290 with the 0.1 s reset.)"""
    vehicle, dm, model, est = parts
    calm = Hover(parts)
    start(calm)
    calm.run(2.0)
    assert calm.ekf.disturbance_scale == 1.0
    held = dataclasses.replace(est, disturbance_random_walk_max=est.disturbance_random_walk)
    scales = {}
    for name, settings in (("adaptive", est), ("held", held)):
        h = Hover(parts, settings=settings, gust_n=0.2)
        start(h)
        h.run(2.0)
        scales[name] = h.ekf.disturbance_scale
    assert scales["adaptive"] > 1.1 and scales["held"] == 1.0


def wobbled_mass(parts, factor: float) -> tuple[float, np.ndarray]:
    """The filter's quad mass (kg) and payload error (3,) m after 2 s of a plant whose quads
    are ``factor`` x the model's, its rotor speeds wobbled +-3 % at 10 Hz about the plant's
    trim (as the inner loop's corrections do: they show the thrust-to-mass ratio)."""
    vehicle, dm, model, est = parts
    h = Hover(parts)
    sim = load_sim_config()
    plant = dataclasses.replace(sim.plant, quad_mass=(factor, factor))
    h.plant = Plant(vehicle, dataclasses.replace(sim, plant=plant))
    h.u = base = h.plant.trim_rotor_speeds.copy()
    start(h)
    for k in range(40):
        h.u = base * (1.0 + 0.03 * (1 if k % 2 else -1))
        h.ekf.add_command(round(h.plant.state().time_s * 1e6), h.u)
        last = h.run(0.05)
    return h.ekf.quad_mass_kg, (last.x - truth(h.plant))[PAYLOAD]


def test_the_quads_mass_is_estimated(parts):
    """Quads 10 % heavier than the model's (the robustness row quad mass x1.1): the filter's
    mass (from vehicle.toml's 0.55 kg) moves towards the plant's 0.605 kg (offline over a
    30 s spiral it reaches 0.599), and stays put on the nominal plant; the payload estimate
    holds either way."""
    mass, err = wobbled_mass(parts, 1.1)
    assert mass > 0.565 and np.linalg.norm(err) < 1e-3
    nominal, err = wobbled_mass(parts, 1.0)
    assert abs(nominal - 0.55) < 0.003 and np.linalg.norm(err) < 1e-3


def _covariance(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).standard_normal((n, n)) * 1e-2
    return a @ a.T + np.eye(n) * 1e-4


def test_the_block_prediction_is_the_dense_one(parts):
    """kernels.propagate (F's identity rows used) gives F P F^T + Q to round-off."""
    vehicle, dm, model, est = parts
    ekf = CableEkf(est, model, dm, IMU_US, vehicle.cable_length)
    F = ekf._F.copy()
    F[: kernels.N_X, kernels.M0] = np.random.default_rng(1).standard_normal(kernels.N_X) * 1e-3
    P = _covariance(kernels.N_Z, 2)
    got = kernels.propagate(P, np.ascontiguousarray(F[: kernels.N_X]), ekf._Q)
    want = F @ P @ F.T + ekf._Q
    assert np.max(np.abs(got - want)) < 1e-12 * np.max(np.abs(want))


def test_the_updates_are_the_kalman_update(parts):
    """kernels.update and gated_update (Cholesky by hand) against K = P H^T S^-1 by numpy; a
    body outside its gate leaves (z, P) as they were, or with a reset adds reset_var first."""
    vehicle, *_ = parts
    P = _covariance(kernels.N_Z, 3)
    z = np.random.default_rng(4).standard_normal(kernels.N_Z)
    _, H = kernels.quad_pose_model(z, 1, vehicle.cable_length)
    R = np.diag([1e-8] * 3 + [1e-6] * 3)
    y = np.random.default_rng(5).standard_normal(6) * 1e-3

    def textbook(P):
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        return z + K @ y, P - K @ S @ K.T, float(y @ np.linalg.solve(S, y))

    zu, Pu, nis = kernels.update(z, P, y, H, R)
    zt, Pt, nist = textbook(P)
    assert np.allclose(zu, zt, rtol=0, atol=1e-12) and np.allclose(Pu, Pt, rtol=0, atol=1e-12)
    assert nis == pytest.approx(nist, rel=1e-9) and np.array_equal(Pu, Pu.T)
    reset = np.full(kernels.N_Z, 1e-2)
    zg, Pg, nisg, outcome = kernels.gated_update(z, P, y, H, R, nis * 2, reset, False)
    assert outcome == 0 and np.array_equal(zg, zu) and np.array_equal(Pg, Pu) and nisg == nis
    zg, Pg, _, outcome = kernels.gated_update(z, P, y, H, R, nis / 2, reset, False)
    assert outcome == 1 and np.array_equal(zg, z) and np.array_equal(Pg, P)
    zg, Pg, nisg, outcome = kernels.gated_update(z, P, y, H, R, nis / 2, reset, True)
    zt, Pt, _ = textbook(P + np.diag(reset))
    assert outcome == 2 and nisg == nis  # the gate's NIS is the one before the reset
    assert np.allclose(zg, zt, rtol=0, atol=1e-12) and np.allclose(Pg, Pt, rtol=0, atol=1e-12)


def test_a_command_sent_before_an_earlier_one_keeps_its_time(parts):
    """Real time: the 5 Hz tick's command goes out ahead of its time, the inner loop's for
    earlier times after it; the simulator holds both, and so does the filter: fed that way it
    estimates what it estimates fed in time order (before: the later command was dropped)."""
    h = Hover(parts)
    vehicle, dm, model, est = parts
    in_order = CableEkf(est, model, dm, IMU_US, vehicle.cable_length)
    u1, u2 = h.u * (1 + 2e-3), h.u * (1 - 2e-3)
    for ekf, commands in (
        (h.ekf, [(0, h.u), (200_000, u2), (100_000, u1)]),
        (in_order, [(0, h.u), (100_000, u1), (200_000, u2)]),
    ):
        for t_us, u in commands:
            ekf.add_command(t_us, u)
        ekf.add_mocap(*h.frame())
    for _ in range(round(0.3e6 / IMU_US)):
        t = h.plant.time_s
        h.plant.set_rotor_speeds(h.u if t < 0.1 - 1e-9 else u1 if t < 0.2 - 1e-9 else u2)
        h.plant.advance(IMU_US * 1e-6)
        s = h.plant.state()
        t_us, force = round(s.time_s * 1e6), specific_force(s)
        for ekf in (h.ekf, in_order):
            for q in range(2):
                ekf.add_imu(t_us, q, s.quad_rates[q], force[q])
            if t_us % 10_000 == 0:
                ekf.add_mocap(*h.frame())
            ekf.advance_to(t_us)
    a, b = h.ekf.advance_to(300_000), in_order.advance_to(300_000)
    assert a.x.tobytes() == b.x.tobytes()
    h.ekf.add_command(150_000, h.u)  # one for the same time replaces, later ones stay
    h.ekf.add_command(150_000, u1)
    h.ekf.add_command(150_000 - 2_000_000, h.u)  # the clock went back: later ones forgotten
    assert [t for t, _ in h.ekf._commands if t > 0] == []
