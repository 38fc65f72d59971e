"""Divergence ends a run with a reason and the sim time, never an exception."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.vehicle import load_vehicle
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()
CONFIG = load_sim_config()


def plant_with_divergence(**fields) -> Plant:
    cfg = dataclasses.replace(CONFIG, divergence=dataclasses.replace(CONFIG.divergence, **fields))
    return Plant(VEHICLE, cfg)


def test_rotors_off_leaves_the_geofence_at_the_free_fall_time():
    plant = Plant(VEHICLE, CONFIG)
    plant.set_rotor_speeds(np.zeros(8))
    result = None
    for _ in range(50):
        result = plant.advance(0.2)
        if result is not None:
            break
    assert result is not None and result.reason == "payload left geofence"
    drop = CONFIG.initial.payload_position_m[2] - CONFIG.divergence.geofence_min_m[2]
    t_fall = np.sqrt(2 * drop / VEHICLE.gravity)
    assert t_fall <= result.time_s < t_fall + plant.step_s
    # Diverged for good: further calls return the same result and do not integrate.
    frozen = plant.state()
    assert plant.advance(0.2) is result and plant.diverged is result
    assert plant.state().time_s == frozen.time_s


def test_tilt_limit_reports_the_quad_and_the_angle():
    plant = plant_with_divergence(geofence_min_m=(-100.0, -100.0, -100.0))
    s = plant.state()
    # Quad 1 level, rolling at 1 rad/s about its principal x axis, rotors off: torque-free,
    # so its tilt grows at exactly 1 rad/s while the free-falling cables stay as they are.
    plant.set_state(
        dataclasses.replace(
            s,
            quad_q=np.array([[1.0, 0, 0, 0], s.quad_q[1]]),
            quad_rates=np.array([[1.0, 0, 0], [0, 0, 0]]),
            rotor_speed=np.zeros(8),
        )
    )
    result = plant.advance(3.0)
    assert result is not None and result.reason.startswith("tilt of quad 1 reached 80.0")
    assert np.radians(80) <= result.time_s < np.radians(80) + plant.step_s


def test_cable_angle_limit():
    plant = plant_with_divergence(max_tilt_deg=180.0, geofence_min_m=(-100.0,) * 3)
    s = plant.state()
    # Quad 2 swings outward about the payload in the quads' plane (beta2 -> -90 deg).
    outward = np.array([np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4)])
    plant.set_state(
        dataclasses.replace(
            s, quad_vel=np.array([[0, 0, 0], 2.0 * outward]), rotor_speed=np.zeros(8)
        )
    )
    result = plant.advance(3.0)
    assert result is not None and result.reason.startswith("cable 2 beta reached -85.0")


def test_non_finite_state_is_a_divergence():
    plant = Plant(VEHICLE, CONFIG)
    s = plant.state()
    plant.set_state(dataclasses.replace(s, quad_rates=np.array([[np.nan, 0, 0], [0, 0, 0]])))
    result = plant.advance(0.2)
    assert result is not None and result.reason == "non-finite state"
    assert result.time_s == pytest.approx(plant.step_s)
