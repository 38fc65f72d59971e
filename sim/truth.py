"""The simulator's announcements for honest metrics: truth samples and the plant it integrates.

Pure: builds TANDEM_TRUTH_SAMPLES / TANDEM_PLANT messages (messages.truth), publishes nothing.
"""

from __future__ import annotations

import numpy as np

from messages.dialect import mavlink as mav
from messages.state import cable_angles
from messages.truth import encode_truth_samples


def truth_messages(samples, period_us: int) -> list:
    """TANDEM_TRUTH_SAMPLES for sim.plant.TruthSamples ``samples`` (none if empty)."""
    if len(samples.time_s) == 0:
        return []
    alpha, beta = cable_angles(samples.quad_pos, samples.payload_pos)  # (K, 2) each
    angles = np.stack([alpha[:, 0], beta[:, 0], alpha[:, 1], beta[:, 1]], axis=1)
    return encode_truth_samples(samples.time_s, samples.payload_pos, angles, period_us)


def plant_message(plant, time_usec: int):
    """TANDEM_PLANT for sim.plant.Plant ``plant``: its params and its physics/disturbances."""
    p, cfg = plant.params, plant.config
    d = cfg.disturbances
    return mav.MAVLink_tandem_plant_message(
        time_usec=int(time_usec),
        quad_mass=list(p.quad_mass),
        payload_mass=p.payload_mass,
        inertia=list(p.inertia),
        cable_length=p.cable_length,
        thrust_coefficient=p.thrust_coefficient,
        horizontal_coefficient=p.horizontal_coefficient,
        arm_length=p.arm_length,
        gravity=p.gravity,
        motor_time_constant=cfg.physics.motor_time_constant_s,
        wind_payload=list(d.wind_force_payload_n),
        wind_quad=list(d.wind_force_quad_n),
        gust_std=d.gust_force_std_n,
        gust_time_constant=d.gust_time_constant_s,
        gust_seed=d.gust_seed,
        physics_rate=cfg.physics.physics_rate_hz,
    )
