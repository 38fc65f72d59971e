"""config/sim.toml: defaults as DESIGN.md states them; every bad value names file and field."""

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
    assert cfg.node.command_timeout_s == 2.0 and cfg.node.state_rate_hz == 50.0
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
            "state_rate_hz = 50.0",
            "state_rate_hz = 0.0",
            r"node\.state_rate_hz: 0.0 Hz out of range",
        ),
        (
            "heartbeat_rate_hz = 1.0",
            "heartbeat_rate_hz = 1.0\nheartbeat = 2",
            r"node\.heartbeat: unknown key",
        ),
        ("[node]", "[nodes]", r"nodes: unknown key"),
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
