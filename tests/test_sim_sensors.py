"""The simulator's sensor models (sim/sensors.py), their wire form (messages/sensors.py), the
plant's recorded advance (sim/plant.py) and their publication by tandem-sim (sim/node.py).

Statistics over long samples: the IMU's white noise from its density, its bias random walk
from the increments, its turn-on bias over seeds; the motion capture's noise, latency,
dropouts (random and scheduled) and outliers. Then the frames on the wire (FRD for
HIGHRES_IMU), the physics unchanged by the recording, lockstep determinism, config errors,
and one real tandem-sim on a Zenoh bus answered tick by tick.
"""

from __future__ import annotations

import dataclasses
import hashlib
import queue
import re
import threading
import time
import types

import numpy as np
import pytest

from common.config import ConfigError, default_config_dir
from common.timing import TimingConfig
from common.vehicle import load_vehicle
from messages import keys
from messages.codec import Codec
from messages.dialect import mavlink as mav
from messages.sensors import (
    IMU_FIELDS_UPDATED,
    ImuSample,
    MocapFrame,
    SensorBatches,
    SensorTick,
    decode_imu,
    decode_mocap,
    decode_sensor_tick,
    encode_imu,
    encode_mocap,
    encode_sensor_tick,
)
from sim.config import ImuConfig, MocapConfig, SensorsConfig, load_sim_config
from sim.plant import Plant
from sim.sensors import Imu, Mocap, SensorSuite, rotate_to_body

CONFIG = load_sim_config()
VEHICLE = load_vehicle()
G = VEHICLE.gravity
SOURCE = (default_config_dir() / "sim.toml").read_text()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
QUIET_IMU = dict(
    gyro_noise_density=0.0, gyro_random_walk=0.0, gyro_turn_on_bias=0.0,
    accel_noise_density=0.0, accel_random_walk=0.0, accel_turn_on_bias=0.0,
)  # fmt: skip
QUIET_MOCAP = dict(position_noise_std_m=0.0, attitude_noise_std_deg=0.0)


def imu_run(cfg: ImuConfig, n: int, seed: int = 3, q=LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """(gyro, accel) (n, 2, 3) of both quads at rest (zero rates, zero acceleration) with
    attitude ``q``."""
    imu = Imu(cfg, G, seed)
    out = imu.measure(
        np.arange(1, n + 1) * round(1e6 / cfg.rate_hz),
        np.broadcast_to(q, (n, 2, 4)),
        np.zeros((n, 2, 3)),
        np.zeros((n, 2, 3)),
    )
    gyro = np.array([s.gyro_flu for s in out]).reshape(n, 2, 3)
    accel = np.array([s.accel_flu for s in out]).reshape(n, 2, 3)
    return gyro, accel


def mocap_run(cfg: MocapConfig, n: int, seed: int = 3) -> list[MocapFrame]:
    """``n`` frames of a fixed pose (quads at (+-1, 0, 1), level; payload at the origin)."""
    t = np.arange(n) * round(1e6 / cfg.rate_hz)
    quads = np.broadcast_to([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]], (n, 2, 3))
    return Mocap(cfg, seed).capture(t, quads, np.broadcast_to(LEVEL, (n, 2, 4)), np.zeros((n, 3)))


# ------------------------------------------------------------------------------------- IMU
def test_imu_white_noise_std_is_density_times_root_rate():
    cfg = ImuConfig()
    quiet = dataclasses.replace(
        cfg, gyro_random_walk=0.0, gyro_turn_on_bias=0.0, accel_random_walk=0.0,
        accel_turn_on_bias=0.0,
    )  # fmt: skip
    gyro, accel = imu_run(quiet, 40_000)
    root = np.sqrt(cfg.rate_hz)
    np.testing.assert_allclose(gyro.std(axis=0), cfg.gyro_noise_density * root, rtol=0.03)
    np.testing.assert_allclose(accel.std(axis=0), cfg.accel_noise_density * root, rtol=0.03)
    assert np.abs(gyro.mean(axis=0)).max() < 5 * cfg.gyro_noise_density * root / 200
    np.testing.assert_allclose(accel.mean(axis=0), [[0.0, 0.0, G]] * 2, atol=1e-3)
    # each axis and quad its own noise: uncorrelated
    flat = gyro.reshape(len(gyro), 6)
    corr = np.corrcoef(flat.T) - np.eye(6)
    assert np.abs(corr).max() < 0.03


def test_imu_bias_random_walk_increments_and_growth():
    cfg = dataclasses.replace(
        ImuConfig(), gyro_noise_density=0.0, accel_noise_density=0.0, gyro_turn_on_bias=0.0,
        accel_turn_on_bias=0.0,
    )  # fmt: skip
    dt = 1.0 / cfg.rate_hz
    gyro, accel = imu_run(cfg, 40_000)
    np.testing.assert_allclose(
        np.diff(gyro, axis=0).std(axis=0), cfg.gyro_random_walk * np.sqrt(dt), rtol=0.03
    )
    np.testing.assert_allclose(
        np.diff(accel, axis=0).std(axis=0), cfg.accel_random_walk * np.sqrt(dt), rtol=0.03
    )
    # the bias wanders as sqrt(t): over 300 seeds, its spread after 1 s is walk * sqrt(1 s)
    drift = np.array([imu_run(cfg, cfg.rate_hz, seed)[0][-1] for seed in range(300)])
    np.testing.assert_allclose(drift.std(), cfg.gyro_random_walk * 1.0, rtol=0.06)


def test_turn_on_bias_spread_over_seeds_and_a_reset_draws_it_again():
    cfg = dataclasses.replace(
        ImuConfig(), gyro_noise_density=0.0, accel_noise_density=0.0, gyro_random_walk=0.0,
        accel_random_walk=0.0,
    )  # fmt: skip
    first = [imu_run(cfg, 1, seed) for seed in range(500)]
    gyro = np.array([g[0] for g, _ in first])
    accel = np.array([a[0] for _, a in first]) - [0.0, 0.0, G]
    np.testing.assert_allclose(gyro.std(), cfg.gyro_turn_on_bias, rtol=0.05)
    np.testing.assert_allclose(accel.std(), cfg.accel_turn_on_bias, rtol=0.05)
    assert abs(gyro.mean()) < 0.1 * cfg.gyro_turn_on_bias
    imu = Imu(ImuConfig(), G, 7)
    bias = imu.gyro_bias.copy(), imu.accel_bias.copy()
    imu.measure([2500], np.broadcast_to(LEVEL, (1, 2, 4)), np.zeros((1, 2, 3)), np.zeros((1, 2, 3)))
    assert not np.array_equal(imu.gyro_bias, bias[0])  # it walked
    imu.reset()
    assert np.array_equal(imu.gyro_bias, bias[0]) and np.array_equal(imu.accel_bias, bias[1])


def test_imu_streams_do_not_depend_on_batches():
    cfg = ImuConfig()
    imu_a, imu_b = Imu(cfg, G, 3), Imu(cfg, G, 3)
    t = np.arange(1, 13) * 2500
    q, w, a = np.broadcast_to(LEVEL, (12, 2, 4)), np.zeros((12, 2, 3)), np.zeros((12, 2, 3))
    one = imu_a.measure(t, q, w, a)
    parts = imu_b.measure(t[:4], q[:4], w[:4], a[:4]) + imu_b.measure(t[4:], q[4:], w[4:], a[4:])
    assert all(
        np.array_equal(x.gyro_flu, y.gyro_flu) and np.array_equal(x.accel_flu, y.accel_flu)
        for x, y in zip(one, parts, strict=True)
    )


def test_accelerometer_at_rest_reads_plus_g_in_the_body_frame():
    """The plant at its trim pose, at rest: the quads' accelerations are zero, the noiseless
    accelerometer reads R^T (0, 0, g) (the trim tilts each quad 8.7 deg: |a| = g, and +g on z
    for a level body), the gyro zero."""
    plant = Plant(VEHICLE, CONFIG)
    _, samples, _ = plant.advance_recorded(0.01, 400)
    assert len(samples) == 4
    assert np.abs(samples.quad_acc).max() < 1e-6 and np.abs(plant.state().quad_acc).max() < 1e-6
    imu = Imu(ImuConfig(**QUIET_IMU), G, 3)
    out = imu.measure(
        np.rint(samples.time_s * 1e6), samples.quad_q, samples.quad_rates, samples.quad_acc
    )
    accel = np.array([s.accel_flu for s in out]).reshape(4, 2, 3)
    np.testing.assert_allclose(accel, rotate_to_body(samples.quad_q, [0.0, 0.0, G]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(accel, axis=2), G, atol=1e-6)
    tilt = np.degrees(np.arccos(accel[..., 2] / G))
    np.testing.assert_allclose(tilt, 8.7462, atol=1e-3)
    assert np.abs([s.gyro_flu for s in out]).max() < 1e-9
    _, level = imu_run(ImuConfig(**QUIET_IMU), 1)
    np.testing.assert_allclose(level[0], [[0.0, 0.0, G]] * 2, atol=1e-12)


# --------------------------------------------------------------------------- the plant
def test_recording_leaves_the_physics_alone():
    """With gusts on: the recorded advance ends in the same state as plain advances, gives
    advance_sampled's truth samples bit for bit, its last record is state(); a record between
    two physics steps is what a plant stepping through that instant computes."""
    cfg = dataclasses.replace(
        CONFIG,
        disturbances=dataclasses.replace(CONFIG.disturbances, gust_force_std_n=0.3, gust_seed=5),
    )
    rec, ref = Plant(VEHICLE, cfg), Plant(VEHICLE, cfg)
    u = rec.trim_rotor_speeds + np.linspace(-20.0, 20.0, 8)
    for p in (rec, ref):
        p.set_rotor_speeds(u)
    records = []
    for _ in range(30):
        div, samples, truth = rec.advance_recorded(0.01, 400, 0.02)
        div_ref, truth_ref = ref.advance_sampled(0.01, 0.02)
        assert div is None and div_ref is None
        assert truth is not None
        assert np.array_equal(truth.time_s, truth_ref.time_s)
        assert np.array_equal(truth.payload_pos, truth_ref.payload_pos)
        assert np.array_equal(truth.quad_pos, truth_ref.quad_pos)
        records.append(samples)
    assert np.array_equal(rec._x, ref._x)
    assert [len(s) for s in records] == [4] * 30
    index = np.concatenate([s.index for s in records])
    assert np.array_equal(index, np.arange(1, 121))
    np.testing.assert_allclose(np.concatenate([s.time_s for s in records]), index / 400)
    end = ref.state()
    last = records[-1].state(3)
    for field in ("quad_pos", "quad_vel", "quad_q", "quad_rates", "quad_acc", "payload_pos"):
        assert np.array_equal(getattr(last, field), getattr(end, field)), field
    # between steps (2.5 ms on a 1 kHz plant): a 2 kHz plant steps through it (no gusts)
    fine_cfg = dataclasses.replace(
        CONFIG, physics=dataclasses.replace(CONFIG.physics, physics_rate_hz=2000)
    )
    coarse, fine = Plant(VEHICLE, CONFIG), Plant(VEHICLE, fine_cfg)
    for p in (coarse, fine):
        p.set_rotor_speeds(u)
    _, samples, _ = coarse.advance_recorded(0.01, 400)
    assert fine.advance(0.0025) is None
    mid = fine.state()
    np.testing.assert_allclose(samples.quad_pos[0], mid.quad_pos, atol=1e-9)
    np.testing.assert_allclose(samples.quad_q[0], mid.quad_q, atol=1e-9)
    np.testing.assert_allclose(samples.quad_acc[0], mid.quad_acc, atol=1e-6)
    assert np.abs(samples.quad_acc[0]).max() > 0.5  # the rotors' imbalance moves them


def test_recording_stops_at_a_divergence_as_the_plain_advance_does():
    rec, ref = Plant(VEHICLE, CONFIG), Plant(VEHICLE, CONFIG)
    u = rec.trim_rotor_speeds.copy()
    u[:4] = [700.0, 300.0, 300.0, 300.0]  # quad 1 flips
    for p in (rec, ref):
        p.set_rotor_speeds(u)
    times = []
    for _ in range(200):
        div, samples, truth = rec.advance_recorded(0.01, 400, 0.02)
        div_ref, truth_ref = ref.advance_sampled(0.01, 0.02)
        assert truth is not None and np.array_equal(truth.payload_pos, truth_ref.payload_pos)
        times += samples.time_s.tolist()
        if div is not None:
            break
    assert div is not None and div == div_ref and "tilt of quad 1" in div.reason
    assert np.array_equal(rec._x, ref._x)
    assert times and times[-1] < div.time_s and times == sorted(times)
    _, after, truth = rec.advance_recorded(0.01, 400, 0.02)  # diverged: nothing more
    assert len(after) == 0 and truth is not None and len(truth.time_s) == 0


# ---------------------------------------------------------------------------- mocap
def test_mocap_noise_matches_its_configuration():
    cfg = MocapConfig()
    frames = mocap_run(cfg, 20_000)
    pos = np.array([f.pos for f in frames])
    err = pos - [[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 0.0, 0.0]]
    np.testing.assert_allclose(err.std(axis=0), cfg.position_noise_std_m, rtol=0.03)
    assert np.abs(err.mean(axis=0)).max() < 3e-5
    q = np.array([f.q for f in frames])  # turned from LEVEL: the error rotation itself
    rotvec = 2.0 * q[..., 1:] * np.sign(q[..., :1])
    np.testing.assert_allclose(
        np.degrees(rotvec.std(axis=0)), cfg.attitude_noise_std_deg, rtol=0.03
    )
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert all(f.visible.all() for f in frames)


def test_mocap_latency_is_delivery_minus_capture():
    suite = SensorSuite(SensorsConfig(), G)
    plant = Plant(VEHICLE, CONFIG)
    delivered = []
    for _ in range(50):
        _, samples, _ = plant.advance_recorded(0.01, 400)
        now_us = round(plant.time_s * 1e6)
        imu, frames = suite.measure(samples, now_us)
        assert len(imu) == 8
        delivered += [(now_us, f.time_us) for f in frames]
    latency_us = round(SensorsConfig().mocap.latency_s * 1e6)
    captures = [c for _, c in delivered]
    assert captures == list(range(10_000, 500_000, 10_000))  # 100 Hz on the grid, in order
    # each delivered at the first step boundary at or after capture + latency
    assert all(now - 10_000 < c + latency_us <= now for now, c in delivered)
    # a 20 ms latency: frames two steps late
    slow = dataclasses.replace(
        SensorsConfig(), mocap=dataclasses.replace(MocapConfig(), latency_s=0.02)
    )
    suite, plant = SensorSuite(slow, G), Plant(VEHICLE, CONFIG)
    got = []
    for _ in range(5):
        _, samples, _ = plant.advance_recorded(0.01, 400)
        now_us = round(plant.time_s * 1e6)
        got.append([now_us - f.time_us for f in suite.measure(samples, now_us)[1]])
    assert got == [[], [], [20_000], [20_000], [20_000]]


def test_random_dropouts_last_their_length_and_cover_the_expected_fraction():
    p, length_s = 0.05, 0.1
    cfg = dataclasses.replace(MocapConfig(), dropout_probability=p, dropout_length_s=length_s)
    frames = mocap_run(cfg, 30_000)
    seen = np.array([f.visible for f in frames])  # (n, 3)
    n_len = round(length_s * cfg.rate_hz)  # frames per dropout
    expected = n_len * p / (n_len * p + 1 - p)  # renewal: a start only while visible
    np.testing.assert_allclose(1.0 - seen.mean(axis=0), expected, rtol=0.06)
    lost = np.array([f.pos for f in frames])[~seen]
    assert np.isnan(lost).all()
    for b in range(3):  # every run of lost frames is a whole number of dropouts
        edges = np.flatnonzero(np.diff(np.concatenate([[1], seen[:, b].astype(int), [1]])))
        runs = edges[1::2] - edges[::2]
        assert len(runs) > 100 and np.all(runs[:-1] % n_len == 0)
    # per body: the three bodies lose frames independently
    both = (~seen[:, 0] & ~seen[:, 1]).mean()
    assert both < 0.5 * (1.0 - seen[:, 0].mean())


def test_scheduled_dropouts_and_no_payload_marker():
    cfg = dataclasses.replace(
        MocapConfig(), dropouts=((1.0, 0.5), (3.0, 0.05)), payload_marker=False
    )
    frames = mocap_run(cfg, 400)
    t = np.array([f.time_us for f in frames]) * 1e-6
    seen = np.array([f.visible for f in frames])
    out = ((t >= 1.0) & (t < 1.5)) | ((t >= 3.0) & (t < 3.05))
    assert out.sum() == 55
    assert np.array_equal(seen[:, 0], ~out) and np.array_equal(seen[:, 1], ~out)
    assert not seen[:, 2].any()
    assert all(np.isnan(f.pos[2]).all() for f in frames)
    assert all(np.isnan(f.q).all() and np.isnan(f.pos).all() for f in np.array(frames)[out])
    assert all(np.isfinite(f.q).all() for f in np.array(frames)[~out])
    # a frame of the parked pose (WAITING) obeys the schedule, from its own stream
    m = Mocap(cfg, 3)
    parked = m.parked(1_200_000, [[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]], [LEVEL, LEVEL], np.zeros(3))
    assert not parked.visible.any()
    after = m.capture([0], np.array([[[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]]]),
                      np.array([[LEVEL, LEVEL]]), np.zeros((1, 3)))  # fmt: skip
    assert np.array_equal(after[0].pos, frames[0].pos, equal_nan=True)  # flight's untouched


def test_outliers_have_their_size_and_frequency():
    cfg = dataclasses.replace(
        MocapConfig(**QUIET_MOCAP), outlier_probability=0.1, outlier_size_m=0.05
    )
    frames = mocap_run(cfg, 10_000)
    err = np.linalg.norm(
        np.array([f.pos for f in frames]) - [[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 0.0, 0.0]],
        axis=2,
    )
    off = err > 1e-9
    np.testing.assert_allclose(off.mean(axis=0), 0.1, atol=0.012)
    np.testing.assert_allclose(err[off], 0.05, rtol=1e-9)
    assert np.array_equal(
        np.array([f.q for f in frames])[:, 0], np.broadcast_to(LEVEL, (10_000, 4))
    )


# ---------------------------------------------------------------------------- the wire
def test_frames_round_trip_through_the_wire():
    tx, rx = Codec(*keys.SIMULATOR), Codec(1, 1)
    s = ImuSample(1_234_500, 1, np.array([0.3, -0.2, 9.7]), np.array([0.01, 0.02, -0.03]))
    msg = encode_imu(s)
    assert (msg.xacc, msg.zacc) == pytest.approx((0.3, -9.7))  # FRD: at rest zacc = -g
    assert (msg.yacc, msg.ygyro, msg.zgyro) == pytest.approx((0.2, -0.02, 0.03))
    assert msg.fields_updated == IMU_FIELDS_UPDATED == (
        mav.HIGHRES_IMU_UPDATED_XACC | mav.HIGHRES_IMU_UPDATED_YACC
        | mav.HIGHRES_IMU_UPDATED_ZACC | mav.HIGHRES_IMU_UPDATED_XGYRO
        | mav.HIGHRES_IMU_UPDATED_YGYRO | mav.HIGHRES_IMU_UPDATED_ZGYRO
    )  # fmt: skip
    assert (msg.xmag, msg.abs_pressure, msg.temperature) == (0.0, 0.0, 0.0)
    back = decode_imu(rx.decode(tx.encode(msg)))
    assert (back.time_us, back.quad) == (1_234_500, 1)
    np.testing.assert_allclose(back.accel_flu, s.accel_flu, rtol=1e-6)
    np.testing.assert_allclose(back.gyro_flu, s.gyro_flu, rtol=1e-6)

    pos = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    f = MocapFrame(2_000_000, pos, q, np.array([True, False, True]))
    back_f = decode_mocap(rx.decode(tx.encode(encode_mocap(f))))
    assert back_f.time_us == 2_000_000 and back_f.visible.tolist() == [True, False, True]
    np.testing.assert_allclose(back_f.pos[[0, 2]], pos[[0, 2]], rtol=1e-7)
    np.testing.assert_allclose(back_f.q[0], q[0])
    assert np.isnan(back_f.pos[1]).all() and np.isnan(back_f.q[1]).all()

    tick = SensorTick(10_000, 1, mav.TANDEM_SIM_STATUS_RUNNING, 8, 1)
    assert decode_sensor_tick(rx.decode(tx.encode(encode_sensor_tick(tick)))) == tick


def test_sensor_batches_group_frames_by_tick_whatever_the_arrival_order():
    imu = [ImuSample(2500 * (j // 2 + 1), j % 2, np.zeros(3), np.zeros(3)) for j in range(16)]
    mocap = [MocapFrame(10_000, np.zeros((3, 3)), np.zeros((2, 4)), np.ones(3, dtype=bool))]
    ticks = [SensorTick(10_000, 1, 1, 8, 0), SensorTick(20_000, 2, 1, 8, 1)]
    b = SensorBatches()
    b.add(ticks[0])  # the tick overtook its frames
    assert b.pop() is None and b.missing() == (8, 0)
    for s in imu[:5]:
        b.add(s)
    b.add(ticks[1])
    assert b.pop() is None and b.missing() == (3, 0)
    for s in imu[5:11]:
        b.add(s)
    tick, got, frames = b.pop()
    assert tick == ticks[0] and got == imu[:8] and frames == []
    assert b.pop() is None and b.missing() == (5, 1)
    b.add(mocap[0])
    for s in imu[11:]:
        b.add(s)
    tick, got, frames = b.pop()
    assert tick == ticks[1] and got == imu[8:] and frames == mocap
    assert b.pop() is None and b.missing() == (0, 0)
    b.add(SensorTick(30_000, 3, 1, 8, 1))  # frames lost: the caller gives up waiting
    b.add(imu[0])
    assert b.pop() is None
    tick, got, frames = b.pop(force=True)
    assert tick.tick == 3 and len(got) == 1 and frames == []
    b.add(imu[1])
    b.clear()
    assert b.pop(force=True) is None and b.missing() == (0, 0)


# ---------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("gyro_noise_density = 1.87e-4", "gyro_noise_density = -1.0",
         r"sensors\.imu\.gyro_noise_density: -1\.0 rad/s/sqrt\(Hz\) out of range"),
        ("rate_hz = 400", "rate_hz = 400.5", r"sensors\.imu\.rate_hz: expected an integer"),
        ("rate_hz = 100 ", "rate_hz = 150 ", r"sensors: mocap\.rate_hz: 150 Hz must divide"),
        ("latency_s = 0.007", "latency_s = -0.001", r"sensors\.mocap\.latency_s: .*out of range"),
        ("payload_marker = true", "payload_marker = 1",
         r"sensors\.mocap\.payload_marker: expected true or false"),
        ("dropouts = []", "dropouts = [[1.0]]", r"sensors\.mocap\.dropouts\[0\]: expected 2"),
        ("dropouts = []", "dropouts = [[1.0, 0.0]]",
         r"sensors\.mocap: dropouts\[0\]: duration 0\.0 s must be > 0"),
        ("dropouts = []", "dropouts = [[-1.0, 0.5]]",
         r"sensors\.mocap\.dropouts\[0\]\[0\]: -1\.0 s out of range"),
        ("dropout_probability = 0.0", "dropout_probability = 1.5",
         r"sensors\.mocap\.dropout_probability: 1\.5 out of range"),
        ("seed = 3", "seed = -3", r"sensors\.seed: -3 out of range"),
        ("seed = 3", "seed = 3\nrate = 4", r"sensors\.rate: unknown key"),
    ],
)  # fmt: skip
def test_bad_sensor_values_name_file_and_key(tmp_path, old, new, pattern):
    assert old in SOURCE
    (tmp_path / "sim.toml").write_text(SOURCE.replace(old, new, 1))
    with pytest.raises(ConfigError, match=r"sim\.toml: " + pattern):
        load_sim_config(tmp_path)


def test_imu_rate_must_be_a_whole_multiple_of_the_actuator_rate(tmp_path):
    text = SOURCE.replace("rate_hz = 400", "rate_hz = 250", 1).replace(
        "rate_hz = 100 ", "rate_hz = 50 ", 1
    )
    (tmp_path / "sim.toml").write_text(text)
    cfg = load_sim_config(tmp_path)  # on its own a valid file (PX4 SITL's 250 Hz)
    where = str(tmp_path / "sim.toml")
    with pytest.raises(
        ConfigError,
        match=re.escape(where) + r": sensors\.imu\.rate_hz: 250 Hz "
        r"must be a whole multiple of timing\.toml actuator_rate_hz \(100 Hz\)",
    ):
        cfg.sensors.check_timing(TimingConfig(), where)  # fmt: skip
    cfg.sensors.check_timing(TimingConfig(actuator_rate_hz=5.0), where)  # 50 samples a step
    fast = dataclasses.replace(cfg.sensors, imu=dataclasses.replace(cfg.sensors.imu, rate_hz=1000))
    with pytest.raises(ConfigError, match=r"sensors\.imu\.rate_hz: 1000 Hz gives 400 IMU frames"):
        fast.check_timing(TimingConfig(actuator_rate_hz=5.0), where)
    CONFIG.sensors.check_timing(TimingConfig())  # the defaults fit
    assert CONFIG.sensors == SensorsConfig()  # sim.toml holds the schema's defaults


def test_tandem_sim_refuses_an_imu_rate_off_the_actuator_grid(tmp_path, capsys):
    import shutil

    from sim.__main__ import main

    cfg = tmp_path / "config"
    shutil.copytree(default_config_dir(), cfg, ignore=shutil.ignore_patterns("keys"))
    timing = (cfg / "timing.toml").read_text()
    (cfg / "timing.toml").write_text(
        timing.replace('sensors = "truth" ', 'sensors = "simulated"', 1)
    )
    sim = SOURCE.replace("rate_hz = 400", "rate_hz = 250", 1).replace(
        "rate_hz = 100 ", "rate_hz = 50 "
    )
    (cfg / "sim.toml").write_text(sim)
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert f"{cfg / 'sim.toml'}: sensors.imu.rate_hz: 250 Hz must be a whole multiple" in err


# ------------------------------------------------------------------ the node, in process
class FakeBus:
    """What SimNode needs of messages.bus.Bus: publish and publish_batch (public frames in
    ``sent``, those addressed to the fc in ``to_fc`` and shown to ``hook``), subscribe,
    addressed_frames (none: the commands are put in ``node._commands``), drops."""

    def __init__(self, hook=None):
        self.sent: list = []
        self.to_fc: list = []
        self.drops: dict = {}
        self.hook = hook

    def subscribe(self, names, callback, sender=None, addressed=False):
        return types.SimpleNamespace(close=lambda: None)

    def addressed_frames(self, names, sender=None):
        return None

    def publish(self, msg, to=None) -> bool:
        if to is None:
            self.sent.append(msg)
            return True
        assert to == keys.FLIGHT_CONTROLLER
        self.to_fc.append(msg)
        if self.hook is not None:
            self.hook(msg)
        return True

    def publish_batch(self, msgs, to=None) -> bool:
        for msg in msgs:
            self.publish(msg, to)
        return True

    def publish_addressed(self, msgs, to):
        self.publish_batch(msgs, to)
        return list(msgs)  # (in place of the frames: publish_copies gets them back)

    def publish_copies(self, name, payloads) -> None:
        for msgs in payloads:
            self.sent.extend(msgs)


def fly_in_process(steps: int, sensors: str = "simulated", seed: int = 3):
    """A SimNode (lockstep, flat out) answered at each tick (each state in truth mode) with
    trim rotor speeds, armed, until ``steps`` steps ran: (the bus, node, wall s/step)."""
    from sim.node import SimNode

    cfg = dataclasses.replace(CONFIG, sensors=dataclasses.replace(CONFIG.sensors, seed=seed))
    plant = Plant(VEHICLE, cfg)
    timing = TimingConfig(sensors=sensors, idle_speed_factor=0.0)
    controls = (plant.trim_rotor_speeds / VEHICLE.rotor_speed_max).tolist() + [0.0] * 8
    armed = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    answer = "TANDEM_SENSOR_TICK" if sensors == "simulated" else "TANDEM_SIM_STATE"
    marks: list[float] = []

    def hook(msg):
        if msg.get_type() != answer:
            return
        if msg.tick >= steps:
            node.stop()
            return
        marks.append(time.perf_counter())
        node._commands.put(
            mav.MAVLink_hil_actuator_controls_message(msg.time_usec, controls, armed, 1)
        )

    bus = FakeBus(hook)
    node = SimNode(plant, VEHICLE, timing, cfg.node, bus)  # type: ignore[arg-type]
    plant.compile_kernels(recorded=True)
    runner = threading.Thread(target=node.run)
    runner.start()
    runner.join(60)
    assert not runner.is_alive()
    per_step = (marks[-1] - marks[1]) / (len(marks) - 2)
    return bus, node, per_step


def first_step(sent: list) -> int:
    """The index of the first message of the first running step (the messages before it are
    the waiting phase's, whose count the wall clock decides)."""
    return next(i for i, m in enumerate(sent) if m.get_type() == "HIGHRES_IMU")


def running(sent: list) -> list:
    return sent[first_step(sent) :]


def payload_digest(msgs: list) -> str:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=25)
    h = hashlib.sha256()
    for m in msgs:
        if m.get_type() in ("HEARTBEAT", "TANDEM_BUS_DROPS", "STATUSTEXT", "TANDEM_PLANT"):
            continue
        m.pack(link)
        h.update(m.get_type().encode() + m.get_payload())
    return h.hexdigest()


def test_lockstep_steps_send_imu_mocap_then_tick_to_the_fc_and_are_deterministic():
    bus, node, _ = fly_in_process(30)
    flight = running(bus.to_fc)
    kinds = [m.get_type() for m in flight]
    # per step: 8 IMU frames, 1 mocap frame (none in the first: the 7 ms latency), the tick;
    # the state is the recorder's and the ground's (their copies), not the fc's
    step = ["HIGHRES_IMU"] * 8 + ["TANDEM_MOCAP", "TANDEM_SENSOR_TICK"]
    assert kinds[:9] == ["HIGHRES_IMU"] * 8 + ["TANDEM_SENSOR_TICK"]
    assert kinds[9 : 9 + 10 * 28] == step * 28
    ticks = [m for m in flight if m.get_type() == "TANDEM_SENSOR_TICK"]
    states = [m for m in bus.sent if m.get_type() == "TANDEM_SIM_STATE"]
    states = [s for s in states if s.sim_status == mav.TANDEM_SIM_STATUS_RUNNING]
    for name in ("HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"):  # the public copies:
        copies = [m for m in bus.sent if m.get_type() == name]  # every frame the fc got
        assert copies == [m for m in bus.to_fc if m.get_type() == name]
    assert [t.time_usec for t in ticks] == [s.time_usec for s in states][: len(ticks)]
    assert [t.tick for t in ticks][:29] == list(range(1, 30))
    assert [(t.imu_count, t.mocap_count) for t in ticks][:29] == [(8, 0)] + [(8, 1)] * 28
    imu = [m for m in flight if m.get_type() == "HIGHRES_IMU"]
    assert [m.id for m in imu[:4]] == [0, 1, 0, 1]
    assert [m.time_usec for m in imu[:8:2]] == [2500, 5000, 7500, 10_000]
    mocap = [m for m in flight if m.get_type() == "TANDEM_MOCAP"]
    assert [m.time_usec for m in mocap[:3]] == [10_000, 20_000, 30_000] and mocap[0].visible == 7
    assert all(m.zacc < -9.0 for m in imu)  # FRD: gravity's reaction along -z
    # WAITING: a parked frame and a tick (no IMU) at each state re-publication
    waiting = bus.to_fc[: first_step(bus.to_fc)]
    assert [m.get_type() for m in waiting[:2]] == ["TANDEM_MOCAP", "TANDEM_SENSOR_TICK"]
    tick0 = waiting[1]
    assert (tick0.time_usec, tick0.imu_count, tick0.mocap_count) == (0, 0, 1)
    assert tick0.sim_status == mav.TANDEM_SIM_STATUS_WAITING
    # the same seed: the same bytes; another seed: other frames
    again, _, _ = fly_in_process(30)
    assert payload_digest(running(again.to_fc)) == payload_digest(flight)
    other, _, _ = fly_in_process(30, seed=4)
    assert payload_digest(running(other.to_fc)) != payload_digest(flight)


def test_truth_mode_sends_no_sensor_frame():
    bus, _, _ = fly_in_process(10, sensors="truth")
    kinds = {m.get_type() for m in bus.sent + bus.to_fc}
    assert not kinds & {"HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"}
    assert {m.get_type() for m in bus.to_fc} == {"TANDEM_SIM_STATE"}  # the fc's, addressed
    assert "TANDEM_SIM_STATE" in kinds


def test_a_reset_restarts_the_sensor_models():
    from sim.commands import ResetRequest
    from sim.node import SimNode

    node = SimNode(
        Plant(VEHICLE, CONFIG), VEHICLE, TimingConfig(sensors="simulated"), CONFIG.node,
        FakeBus(),  # type: ignore[arg-type]
    )  # fmt: skip
    suite = node.case.sensors
    assert suite is not None
    start = suite.imu.gyro_bias.copy()
    _, samples, _ = node.plant.advance_recorded(0.05, 400)
    suite.measure(samples, 50_000)
    assert not np.array_equal(suite.imu.gyro_bias, start)
    node._reset_request = ResetRequest((255, 190))
    node._reset.set()
    assert node._park_if_asked()
    assert np.array_equal(suite.imu.gyro_bias, start) and suite.due(10**9) == []


# ------------------------------------------------------------------ tandem-sim, for real
@pytest.mark.slow
def test_tandem_sim_in_lockstep_with_sensors_answered_tick_by_tick(tmp_path):
    """tandem-sim alone (sensors = "simulated", lockstep) and a test client on a real Zenoh
    bus signing as the fc: it answers every TANDEM_SENSOR_TICK with HIL_ACTUATOR_CONTROLS at
    trim (armed), and over 20 steps each tick's counts are its frames: 8 HIGHRES_IMU on the
    IMU grid of its step and the TANDEM_MOCAP delivered in it (capture + latency). Zenoh
    orders frames per key only (messages/README.md): a tick may overtake some of its frames
    on the way, so a receiver waits for the counts; the publication order (frames, tick,
    state) is the in-process test's."""
    from tests.sil import Node, Tap, make_config_dir

    cfg = make_config_dir(tmp_path, sensors="simulated")
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    names = ["HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"]
    tap = Tap(cfg, names, identity=keys.FLIGHT_CONTROLLER, addressed=True)  # as the fc
    truth = Tap(cfg, ["TANDEM_SIM_STATE"])  # (the readers table keeps it from the fc's id)
    trim = Plant(VEHICLE, CONFIG).trim_rotor_speeds / VEHICLE.rotor_speed_max
    controls = trim.tolist() + [0.0] * 8
    armed = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    ticks: queue.Queue = queue.Queue()
    tap.bus.subscribe(["TANDEM_SENSOR_TICK"], lambda m, k: ticks.put(m), addressed=True)
    batches, lock = SensorBatches(), threading.Lock()  # as an fc would group the frames
    decoders = {"HIGHRES_IMU": decode_imu, "TANDEM_MOCAP": decode_mocap,
                "TANDEM_SENSOR_TICK": decode_sensor_tick}  # fmt: skip

    def on_frame(m, k):
        if m.time_usec == 0:  # the waiting phase's (its count of frames is the wall clock's)
            return
        with lock:
            batches.add(decoders[m.get_type()](m))

    tap.bus.subscribe(list(decoders), on_frame, addressed=True)
    try:
        tick = ticks.get(timeout=60)  # the first (WAITING) tick: the sim is up
        while tick.tick < 21:
            tap.bus.publish(
                mav.MAVLink_hil_actuator_controls_message(tick.time_usec, controls, armed, 1),
                to=keys.SIMULATOR,
            )
            tick = ticks.get(timeout=10)
        time.sleep(0.3)  # the last frames on their way
        got = list(tap.messages)
    finally:
        tap.close()
        truth.close()
        assert sim.stop(timeout=30) == 0, sim.log()
    by_kind = {name: [m for m in got if m.get_type() == name] for name in names}
    by_kind["TANDEM_SIM_STATE"] = truth.of("TANDEM_SIM_STATE")
    running_ticks = [
        m for m in by_kind["TANDEM_SENSOR_TICK"] if m.sim_status == mav.TANDEM_SIM_STATUS_RUNNING
    ]
    assert [t.tick for t in running_ticks[:20]] == list(range(1, 21)), sim.log()
    imu, mocap = by_kind["HIGHRES_IMU"], by_kind["TANDEM_MOCAP"]
    assert [m.time_usec for m in imu[:160]] == [2500 * (j // 2 + 1) for j in range(160)]
    assert [m.id for m in imu[:160]] == [0, 1] * 80  # per key in order
    latency_us = round(CONFIG.sensors.mocap.latency_s * 1e6)
    flight_mocap = [m for m in mocap if m.time_usec > 0]  # (time 0: the parked pose's)
    assert [m.time_usec for m in flight_mocap[:19]] == [10_000 * (n + 1) for n in range(19)]
    assert all(m.visible == 7 for m in flight_mocap)
    states = {s.time_usec for s in by_kind["TANDEM_SIM_STATE"]}
    for n, tick in enumerate(running_ticks[:20]):
        now, before = tick.time_usec, tick.time_usec - 10_000
        assert now == 10_000 * (n + 1) and now in states
        mine = [m for m in imu if before < m.time_usec <= now]
        delivered = [m for m in flight_mocap if before < m.time_usec + latency_us <= now]
        assert (tick.imu_count, tick.mocap_count) == (len(mine), len(delivered)) == (8, min(n, 1))
    with lock:  # SensorBatches hands out the same frames, tick by tick
        popped = [batches.pop() for _ in range(40)]
    flight = [
        p for p in popped if p is not None and p[0].sim_status == mav.TANDEM_SIM_STATUS_RUNNING
    ]
    assert len(flight) >= 20
    for n, (tick, mine, delivered) in enumerate(flight[:20]):
        assert tick.tick == n + 1 and [s.time_us for s in mine] == [
            tick.time_us - 10_000 + 2500 * (j // 2 + 1) for j in range(8)
        ]
        assert [f.time_us + latency_us for f in delivered] == (
            [] if n == 0 else [tick.time_us - 3000]
        )


@pytest.mark.slow
def test_tandem_sim_in_real_time_publishes_at_the_sensor_rates(tmp_path):
    """Real time: commands at trim every 10 ms for 1 s; the IMU at 400 Hz per quad on its grid,
    the motion capture at 100 Hz, a tick per state whose counts add up to the frames."""
    from tests.sil import Node, Tap, make_config_dir

    edits = [(r'^mode = "lockstep"', 'mode = "realtime"')]
    cfg = make_config_dir(tmp_path, sensors="simulated", **{"timing.toml": edits})
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    names = ["HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"]
    tap = Tap(cfg, names, keys.FLIGHT_CONTROLLER, addressed=True)  # as the fc
    controls = (Plant(VEHICLE, CONFIG).trim_rotor_speeds / VEHICLE.rotor_speed_max).tolist()
    armed = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    try:
        assert tap.wait_for(lambda: tap.of("TANDEM_SENSOR_TICK"), 60), sim.log()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            last = tap.of("TANDEM_SENSOR_TICK")[-1]
            lead_us = 0 if last.sim_status == mav.TANDEM_SIM_STATUS_WAITING else 10_000
            tap.bus.publish(  # (the first, as the fc's, answers the parked state: no lead)
                mav.MAVLink_hil_actuator_controls_message(
                    last.time_usec + lead_us, controls + [0.0] * 8, armed, 0
                ),
                to=keys.SIMULATOR,
            )
            time.sleep(0.01)
        time.sleep(0.2)
    finally:
        tap.close()
        assert sim.stop(timeout=30) == 0, sim.log()
    ticks = [
        m for m in tap.of("TANDEM_SENSOR_TICK") if m.sim_status == mav.TANDEM_SIM_STATUS_RUNNING
    ]
    imu = tap.of("HIGHRES_IMU")
    mocap = [m for m in tap.of("TANDEM_MOCAP") if m.time_usec > 0]  # (0: the parked pose's)
    assert len(ticks) > 50, sim.log()
    span_s = (ticks[-1].time_usec - ticks[0].time_usec) * 1e-6
    assert len(imu) == pytest.approx(2 * 400 * span_s, rel=0.1)
    assert len(mocap) == pytest.approx(100 * span_s, rel=0.1)
    times = [m.time_usec for m in imu]
    assert all(t % 2500 == 0 for t in times)
    assert all(b - a in (0, 2500) for a, b in zip(times, times[1:], strict=False))
    # the counts are the frames (the last ticks' frames may still be on their way at close)
    cut = ticks[-5].time_usec
    counted = [t for t in ticks if t.time_usec <= cut]
    latency_us = round(CONFIG.sensors.mocap.latency_s * 1e6)
    assert sum(t.imu_count for t in counted) == len([t for t in times if t <= cut])
    delivered = [m for m in mocap if m.time_usec + latency_us <= cut]
    assert sum(t.mocap_count for t in counted) == len(delivered)
