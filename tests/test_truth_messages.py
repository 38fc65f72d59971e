"""Truth samples and the plant announcement survive the wire (real MAVLink frames)."""

from __future__ import annotations

import dataclasses

import numpy as np

from common.vehicle import load_vehicle
from messages.codec import Codec
from messages.keys import SIMULATOR
from messages.state import cable_angles
from messages.truth import decode_plant, decode_truth_samples
from sim.config import load_sim_config
from sim.plant import Plant
from sim.truth import plant_message, truth_messages


def test_truth_samples_round_trip_through_frames():
    cfg = load_sim_config()
    plant = Plant(load_vehicle(), cfg)
    plant.set_rotor_speeds(plant.trim_rotor_speeds + np.linspace(-10, 10, 8))
    _, samples = plant.advance_sampled(0.2, 0.02)
    msgs = truth_messages(samples, 20_000)
    assert [m.count for m in msgs] == [8, 2]
    tx, rx = Codec(*SIMULATOR), Codec(1, 1)
    t, pos, ang = (np.concatenate(a) for a in zip(
        *(decode_truth_samples(rx.decode(tx.encode(m))) for m in msgs), strict=True
    ))  # fmt: skip
    np.testing.assert_allclose(t, samples.time_s, atol=1e-9)
    np.testing.assert_allclose(pos, samples.payload_pos, atol=1e-6)  # float32 on the wire
    alpha, beta = cable_angles(samples.quad_pos, samples.payload_pos)
    np.testing.assert_allclose(ang[:, [0, 2]], alpha, atol=1e-6)
    np.testing.assert_allclose(ang[:, [1, 3]], beta, atol=1e-6)
    assert np.abs(ang[:, 1] - np.radians(45.0)).max() < 0.01  # beta1 near +45 deg


def test_plant_announcement_says_what_the_simulator_integrates():
    cfg = load_sim_config()
    cfg = dataclasses.replace(
        cfg, plant=dataclasses.replace(cfg.plant, quad_mass=(0.9, 1.1), payload_mass=1.2)
    )
    v = load_vehicle()
    msg = Codec(1, 1).decode(Codec(*SIMULATOR).encode(plant_message(Plant(v, cfg), 0)))
    plant = decode_plant(msg)
    np.testing.assert_allclose(
        plant["quad_mass"], [0.9 * v.quad_mass, 1.1 * v.quad_mass], rtol=1e-6
    )
    np.testing.assert_allclose(plant["payload_mass"], 1.2 * v.payload_mass, rtol=1e-6)
    assert plant["physics_rate"] == 1000 and plant["gust_std"] == 0.0
