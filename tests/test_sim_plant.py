"""The simulator's plant: trim from its own balance, rotor force model, API behaviour, disturbances."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.vehicle import load_vehicle
from sim import dynamics
from sim import layout as L
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()
CONFIG = load_sim_config()


def plant_with(**tables) -> Plant:
    """A plant with some config tables' fields replaced: plant_with(physics={...})."""
    cfg = CONFIG
    for table, fields in tables.items():
        cfg = dataclasses.replace(
            cfg, **{table: dataclasses.replace(getattr(cfg, table), **fields)}
        )
    return Plant(VEHICLE, cfg)


def test_trim_matches_closed_form_and_stays_at_rest():
    plant = Plant(VEHICLE, CONFIG)
    m_q, m_p, g = VEHICLE.quad_mass, VEHICLE.payload_mass, VEHICLE.gravity
    theta = np.arctan((m_p / 2) / (m_q + m_p / 2))
    np.testing.assert_allclose(plant.trim.euler_rad[:, 1], [-theta, theta], atol=1e-12)
    assert np.degrees(theta) == pytest.approx(8.7462, abs=1e-4)
    assert plant.hover_rotor_speed == pytest.approx(449.01, abs=0.005)
    thrust = 4 * VEHICLE.thrust_coefficient * plant.hover_rotor_speed**2
    assert thrust == pytest.approx(g * np.hypot(m_p / 2, m_q + m_p / 2), rel=1e-12)
    s = plant.state()
    np.testing.assert_allclose(
        s.quad_pos, [[-(0.5**0.5), 0, 0.5**0.5], [0.5**0.5, 0, 0.5**0.5]], atol=1e-15
    )
    np.testing.assert_allclose(s.cable_tension, m_p * g / (2 * np.cos(np.pi / 4)), rtol=1e-12)
    assert s.cable_taut.all()
    assert plant.advance(2.0) is None
    s = plant.state()
    assert s.time_s == pytest.approx(2.0)
    assert np.abs(s.payload_pos).max() < 1e-9
    assert np.abs(s.quad_rates).max() < 1e-9


def test_rotor_forces_match_a_sum_over_rotor_points():
    rng = np.random.default_rng(3)
    p = dynamics.parameters(CONFIG.plant.parameters(VEHICLE), CONFIG.physics)
    arm, kf, km = VEHICLE.arm_length, VEHICLE.thrust_coefficient, VEHICLE.horizontal_coefficient
    inertia = np.diag([VEHICLE.inertia_xx, VEHICLE.inertia_yy, VEHICLE.inertia_zz])
    e = np.eye(3)
    points = arm * np.array([e[0], e[1], -e[0], -e[1]])
    for _ in range(10):
        x = rng.normal(size=L.NX)
        x[L.ROTOR :] = rng.uniform(0, 700, 8)
        dx, lam = np.zeros(L.NX), np.zeros(2)
        dynamics.derivative(x, x[L.ROTOR :], p, np.zeros(L.NE), np.zeros(2, bool), dx, lam)
        for k in range(2):
            qw, qx, qy, qz = x[L.QUAT[k] : L.QUAT[k] + 4] / np.linalg.norm(
                x[L.QUAT[k] : L.QUAT[k] + 4]
            )
            rot = np.array(
                [
                    [1 - 2 * (qy**2 + qz**2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                    [2 * (qx * qy + qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz - qw * qx)],
                    [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)],
                ]
            )
            w2 = x[L.ROTOR + 4 * k : L.ROTOR + 4 * k + 4] ** 2
            horizontal = km * np.array([w2[0] * e[1], w2[1] * e[0], -w2[2] * e[1], -w2[3] * e[0]])
            forces = kf * w2[:, None] * e[2] + horizontal  # body frame, per rotor (eq. 4)
            torque = np.cross(points, forces).sum(axis=0)  # at the rotor positions (eq. 5)
            w = x[L.RATE[k] : L.RATE[k] + 3]
            expect_acc = rot @ forces.sum(axis=0) / VEHICLE.quad_mass - [0, 0, VEHICLE.gravity]
            expect_wdot = np.linalg.solve(inertia, torque - np.cross(w, inertia @ w))
            np.testing.assert_allclose(
                dx[L.VEL[k] : L.VEL[k] + 3], expect_acc, rtol=1e-12, atol=1e-12
            )
            np.testing.assert_allclose(
                dx[L.RATE[k] : L.RATE[k] + 3], expect_wdot, rtol=1e-10, atol=1e-10
            )


def test_rotor_commands_are_clipped_and_non_finite_rejected():
    plant = Plant(VEHICLE, CONFIG)
    plant.set_rotor_speeds(np.array([-5.0, 800.0, 300, 300, 300, 300, 300, 300]))
    assert plant.state().rotor_speed[:2].tolist() == [0.0, 700.0]
    with pytest.raises(ValueError, match="non-finite"):
        plant.set_rotor_speeds(np.array([np.nan] + [300.0] * 7))
    with pytest.raises(ValueError, match="shape"):
        plant.set_rotor_speeds(np.zeros(4))
    with pytest.raises(ValueError, match="whole number"):
        plant.advance(0.0005)


def test_motor_lag_is_first_order():
    tau = 0.05
    plant = plant_with(physics={"motor_time_constant_s": tau})
    start = plant.hover_rotor_speed
    plant.set_rotor_speeds(np.full(8, 600.0))
    assert plant.state().rotor_speed[0] == pytest.approx(start)
    plant.advance(0.1)
    expected = 600.0 + (start - 600.0) * np.exp(-0.1 / tau)
    np.testing.assert_allclose(plant.state().rotor_speed, expected, rtol=1e-8)


def test_wind_accelerates_the_centre_of_mass_by_total_force():
    wind_q, wind_p = np.array([0.3, -0.1, 0.2]), np.array([-0.2, 0.4, 0.0])
    plant = plant_with(
        disturbances={"wind_force_quad_n": tuple(wind_q), "wind_force_payload_n": tuple(wind_p)}
    )
    plant.set_rotor_speeds(np.zeros(8))
    plant.advance(0.5)
    m_total = 2 * VEHICLE.quad_mass + VEHICLE.payload_mass
    expected = (2 * wind_q + wind_p - [0, 0, m_total * VEHICLE.gravity]) * 0.5
    np.testing.assert_allclose(plant.momentum(), expected, atol=1e-12)


def test_gusts_are_seeded_and_independent_of_call_split():
    gusty = {"gust_force_std_n": 0.2, "gust_time_constant_s": 0.5}

    def run(seed, chunks):
        plant = plant_with(disturbances={**gusty, "gust_seed": seed})
        for duration in chunks:
            plant.advance(duration)
        return plant.state().payload_pos

    a = run(7, [1.0])
    np.testing.assert_array_equal(a, run(7, [0.2] * 5))
    assert np.abs(a - run(8, [1.0])).max() > 1e-4
    assert np.abs(a).max() > 1e-3  # the gusts moved the payload off trim


def test_published_noise_is_seeded_and_leaves_the_truth_alone():
    quiet = Plant(VEHICLE, CONFIG)
    s, pub = quiet.state(), quiet.published_state()
    np.testing.assert_array_equal(s.quad_pos, pub.quad_pos)
    noisy_cfg = {"position_noise_std_m": 0.01, "attitude_noise_std_rad": 0.02}
    noisy = plant_with(disturbances=noisy_cfg)
    first = [noisy.published_state() for _ in range(200)]
    truth = noisy.state()
    np.testing.assert_array_equal(truth.quad_pos, s.quad_pos)
    errors = np.array([f.payload_pos - truth.payload_pos for f in first])
    assert errors.std() == pytest.approx(0.01, rel=0.1)
    dots = np.abs([np.sum(f.quad_q * truth.quad_q, axis=1) for f in first])
    angles = 2 * np.arccos(np.clip(dots, -1, 1))
    assert np.sqrt(np.mean(angles**2)) == pytest.approx(0.02 * np.sqrt(3), rel=0.1)
    again = plant_with(disturbances=noisy_cfg).published_state()
    np.testing.assert_array_equal(again.payload_pos, first[0].payload_pos)


def test_reset_restores_the_initial_state():
    plant = Plant(VEHICLE, CONFIG)
    before = plant.state()
    plant.set_rotor_speeds(np.full(8, 500.0))
    plant.advance(0.3)
    plant.reset()
    after = plant.state()
    assert after.time_s == 0.0 and plant.diverged is None
    np.testing.assert_array_equal(after.quad_q, before.quad_q)
    np.testing.assert_array_equal(after.rotor_speed, before.rotor_speed)


def test_sampled_advance_is_the_same_physics_as_one_advance():
    """Truth sampling splits the advance; with gusts on, the end state is bit-identical and
    each sample is the state at its time."""
    cfg = dataclasses.replace(
        CONFIG,
        disturbances=dataclasses.replace(CONFIG.disturbances, gust_force_std_n=0.3, gust_seed=5),
    )
    one, split = Plant(VEHICLE, cfg), Plant(VEHICLE, cfg)
    u = one.trim_rotor_speeds + np.linspace(-20.0, 20.0, 8)
    for p in (one, split):
        p.set_rotor_speeds(u)
    assert one.advance(0.2) is None
    div, samples = split.advance_sampled(0.2, 0.02)
    assert div is None
    a, b = one.state(), split.state()
    assert np.array_equal(a.payload_pos, b.payload_pos)
    assert np.array_equal(a.quad_q, b.quad_q)
    np.testing.assert_allclose(samples.time_s, np.arange(1, 11) * 0.02, atol=1e-12)
    assert np.array_equal(samples.payload_pos[-1], b.payload_pos)
    assert np.array_equal(samples.quad_pos[-1], b.quad_pos)
    check = Plant(VEHICLE, cfg)
    check.set_rotor_speeds(u)
    assert check.advance(0.1) is None
    assert np.array_equal(samples.payload_pos[4], check.state().payload_pos)
    # steps shorter than the sample period (the 100 Hz lockstep step, 50 Hz truth): samples
    # on the absolute grid of sim time, the same physics as one advance
    stepped = Plant(VEHICLE, cfg)
    stepped.set_rotor_speeds(u)
    parts = [stepped.advance_sampled(0.01, 0.02)[1] for _ in range(20)]
    assert [len(p.time_s) for p in parts] == [0, 1] * 10
    assert np.array_equal(stepped.state().payload_pos, b.payload_pos)
    assert np.array_equal(np.concatenate([p.payload_pos for p in parts]), samples.payload_pos)
    with pytest.raises(ValueError, match="not a whole number"):
        split.advance_sampled(0.2, 0.0305)


def test_compile_kernels_compiles_in_a_fresh_process_and_leaves_the_flight_alone(tmp_path):
    """A fresh environment has no kernel cache: compile_kernels must compile the physics
    kernels (a real-time sim calls it before its first state, so the first armed slice does
    not stall for seconds) without moving the state, the gust stream or the step count."""
    code = (
        "from common.vehicle import load_vehicle\n"
        "from sim import dynamics\n"
        "from sim.config import load_sim_config\n"
        "from sim.plant import Plant\n"
        "p = Plant(load_vehicle(), load_sim_config())\n"
        "before = len(dynamics.run.signatures)\n"
        "p.compile_kernels()\n"
        "print(before, len(dynamics.run.signatures))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))  # no cache: a real compile
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300,
        cwd=Path(__file__).resolve().parent.parent, check=True,
    ).stdout.split()  # fmt: skip
    assert out == ["0", "1"], out

    gusty = {"wind_force_quad_n": (0.3, 0.0, 0.0), "gust_force_std_n": 0.2}
    a, b = plant_with(disturbances=gusty), plant_with(disturbances=gusty)
    for plant in (a, b):
        plant.set_rotor_speeds(plant.trim_rotor_speeds * 1.01)
    b.compile_kernels()
    a.advance(0.2), b.advance(0.2)
    sa, sb = a.state(), b.state()
    assert sa.time_s == sb.time_s == pytest.approx(0.2)
    for field in dataclasses.fields(sa):
        np.testing.assert_array_equal(getattr(sa, field.name), getattr(sb, field.name))
