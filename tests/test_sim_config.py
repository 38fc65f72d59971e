"""config/sim.toml: defaults as docs/architecture.md states them; every bad value names file
and field."""

from __future__ import annotations

import pytest

from common.config import ConfigError, default_config_dir
from sim.config import load_sim_config

SOURCE = (default_config_dir() / "sim.toml").read_text()


def test_defaults():
    cfg = load_sim_config()
    assert cfg.physics.physics_rate_hz == 1000 and cfg.physics.motor_time_constant_s == 0.0
    assert cfg.initial.alpha_deg == (90.0, 90.0) and cfg.initial.beta_deg == (45.0, -45.0)
    assert cfg.divergence.max_tilt_deg == 80.0 and cfg.divergence.max_cable_beta_deg == 85.0
    assert cfg.disturbances.gust_force_std_n == 0.0 and cfg.disturbances.position_noise_std_m == 0.0
    assert cfg.node.command_timeout_s == 2.0 and cfg.node.state_rate_hz == 100.0
    assert cfg.node.heartbeat_rate_hz == 1.0


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        (
            "physics_rate_hz = 1000",
            "physics_rate_hz = 0",
            r"physics\.physics_rate_hz: 0 Hz out of range",
        ),
        (
            "physics_rate_hz = 1000",
            "physics_rate_hz = 1000.5",
            r"physics\.physics_rate_hz: expected an integer",
        ),
        (
            "motor_time_constant_s = 0.0",
            "motor_time_constant_s = 0.0001",
            r"physics: motor_time_constant_s: .*below one physics step",
        ),
        (
            "beta_deg = [45.0, -45.0]",
            "beta_deg = [45.0]",
            r"initial\.beta_deg: expected 2 elements",
        ),
        (
            "beta_deg = [45.0, -45.0]",
            "beta_deg = [95.0, -45.0]",
            r"initial\.beta_deg\[0\]: .*out of range",
        ),
        (
            "alpha_deg = [90.0, 90.0]",
            "alpha_deg = [90.0, 60.0]",
            r"initial: alpha_deg, beta_deg: the cables cannot hold",
        ),
        (
            "beta_deg = [45.0, -45.0]",
            "beta_deg = [45.0, 30.0]",
            r"initial: alpha_deg, beta_deg: the cables cannot hold",
        ),
        (
            "geofence_max_m = [10.0, 10.0, 20.0]",
            "geofence_max_m = [10.0, -20.0, 20.0]",
            r"divergence: geofence_min_m\[1\] = -10.0 must be below",
        ),
        ("gust_seed = 1", "gust_seed = -1", r"disturbances\.gust_seed: -1 out of range"),
        (
            "state_rate_hz = 100.0",
            "state_rate_hz = 0.0",
            r"node\.state_rate_hz: 0.0 Hz out of range",
        ),
        (
            "heartbeat_rate_hz = 1.0",
            "heartbeat_rate_hz = 1.0\nheartbeat = 2",
            r"node\.heartbeat: unknown key",
        ),
        ("[node]", "[nodes]", r"nodes: unknown key"),
        (  # a sim.toml from before the idle pace moved: says where it went
            "heartbeat_rate_hz = 1.0",
            "heartbeat_rate_hz = 1.0\nidle_speed_factor = 1.0",
            r"node\.idle_speed_factor: this setting moved to timing\.toml \(idle_speed_factor\)",
        ),
    ],
)
def test_errors_name_file_and_field(tmp_path, old, new, pattern):
    assert old in SOURCE
    (tmp_path / "sim.toml").write_text(SOURCE.replace(old, new, 1))
    with pytest.raises(ConfigError, match=r"sim\.toml: " + pattern):
        load_sim_config(tmp_path)


def test_missing_table_names_it(tmp_path):
    (tmp_path / "sim.toml").write_text(SOURCE.split("[node]")[0])
    with pytest.raises(ConfigError, match=r"sim\.toml: node: missing required key"):
        load_sim_config(tmp_path)


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match=r"sim\.toml: file not found"):
        load_sim_config(tmp_path)


def test_plant_defaults_to_the_controller_model():
    from common.vehicle import load_vehicle

    cfg = load_sim_config()
    assert cfg.plant.nominal
    v = load_vehicle()
    p = cfg.plant.parameters(v)
    assert p.quad_mass == (v.quad_mass, v.quad_mass) and p.payload_mass == v.payload_mass
    assert p.inertia == (v.inertia_xx, v.inertia_yy, v.inertia_zz)


def test_plant_factors_scale_the_vehicle(tmp_path):
    from common.vehicle import load_vehicle

    text = (
        SOURCE.replace("quad_mass = [1.0, 1.0]", "quad_mass = [0.9, 1.1]")
        .replace("quad_inertia = [1.0, 1.0, 1.0]", "quad_inertia = [0.8, 1.2, 1.0]")
        .replace("payload_mass = 1.0", "payload_mass = 1.3")
    )
    (tmp_path / "sim.toml").write_text(text)
    v = load_vehicle()
    p = load_sim_config(tmp_path).plant.parameters(v)
    assert p.quad_mass == pytest.approx((0.9 * v.quad_mass, 1.1 * v.quad_mass))
    assert p.inertia == pytest.approx((0.8 * v.inertia_xx, 1.2 * v.inertia_yy, v.inertia_zz))
    assert p.payload_mass == pytest.approx(1.3 * v.payload_mass)


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("payload_mass = 1.0", "payload_mass = 0.0", r"plant\.payload_mass: 0\.0 out of range"),
        ("payload_mass = 1.0", "payload_mass = -1.2", r"plant\.payload_mass: -1\.2 out of range"),
        ("payload_mass = 1.0", "payload_mass = nan", r"plant\.payload_mass: must be finite"),
        ("quad_mass = [1.0, 1.0]", "quad_mass = [1.0]", r"plant\.quad_mass: expected 2 elements"),
        ("quad_mass = [1.0, 1.0]", "quad_mass = [1.0, -0.5]", r"plant\.quad_mass\[1\]: -0\.5 out"),
        (
            "quad_inertia = [1.0, 1.0, 1.0]",
            "quad_inertia = [1.0, 1.0]",
            r"plant\.quad_inertia: expected 3 elements",
        ),
        (
            "quad_inertia = [1.0, 1.0, 1.0]",
            "quad_inertia = [1.0, nan, 1.0]",
            r"plant\.quad_inertia\[1\]: must be finite",
        ),
        ("cable_length = 1.0", "cable_length = 0", r"plant\.cable_length: 0\.0 out of range"),
        (
            "thrust_coefficient = 1.0",
            "thrust_coefficient = -1.0",
            r"plant\.thrust_coefficient: -1\.0 out of range",
        ),
        (
            "moment_coefficient = 1.0",
            "moment_coefficient = inf",
            r"plant\.moment_coefficient: must be finite",
        ),
        ("cable_length = 1.0", "cable_lenght = 1.0", r"plant\.cable_lenght: unknown key"),
    ],
)
def test_bad_plant_values_name_file_and_key(tmp_path, old, new, pattern):
    assert old in SOURCE.split("[physics]")[0]
    head, tail = SOURCE.split("[physics]", 1)
    (tmp_path / "sim.toml").write_text(head.replace(old, new, 1) + "[physics]" + tail)
    with pytest.raises(ConfigError, match=r"sim\.toml: " + pattern):
        load_sim_config(tmp_path)
