"""controller.toml: the paper's values load, bad input names file and field, presets work.

The controller period lives in timing.toml and the state bounds in bounds.toml only;
controller.toml rejects both as unknown keys.
"""

from __future__ import annotations

import math
import re
from dataclasses import FrozenInstanceError

import pytest

from common.bounds import load_bounds
from common.config import ConfigError, default_config_dir
from common.timing import load_timing
from flight.config import load_controller_config

SOURCE = (default_config_dir() / "controller.toml").read_text()
BOUNDS_SOURCE = (default_config_dir() / "bounds.toml").read_text()


def write(tmp_path, text, bounds_text=BOUNDS_SOURCE):
    (tmp_path / "controller.toml").write_text(text)
    (tmp_path / "bounds.toml").write_text(bounds_text)
    return tmp_path


def edited(old, new):
    assert old in SOURCE, old
    return SOURCE.replace(old, new, 1)


def test_defaults_are_the_papers_but_the_rate_weights_and_bands():
    cfg = load_controller_config()
    assert cfg.controller == "mpc" and cfg.horizon == 10
    assert load_timing().control_period_s == 0.2
    paper_q = (1000.0, 1.0) * 3 + (1.0,) * 20
    rates = [11, 13, 15, 21, 23, 25]  # dphi, dtheta, dpsi of both quads (issue 10)
    q = tuple(100.0 if i in rates else w for i, w in enumerate(paper_q))
    assert cfg.q_diag == q and cfg.qf_diag == q
    paper = load_controller_config(preset="paper")
    assert paper.q_diag == paper_q and paper.qf_diag == paper_q
    assert cfg.cable_band_widening_deg == 2.0 and paper.cable_band_widening_deg == 0.0
    assert math.isclose(cfg.band_margin_rad, math.radians(0.5 - 2.0))
    assert math.isclose(paper.band_margin_rad, math.radians(0.5))
    assert cfg.r_diag == (1e-4, 1e-3) * 4
    assert cfg.q.shape == (26, 26) and cfg.r.shape == (8, 8)
    b = cfg.bounds
    assert b.payload_x_min_m == -0.5
    assert math.isclose(b.alpha_min_rad, math.radians(88)) and b.alpha_max_deg == 92
    assert math.isclose(b.beta_abs_min_rad, math.pi * 40 / 180) and b.beta_abs_max_deg == 50
    assert cfg.bound_tightening_deg == 0.5
    assert math.isclose(cfg.tightening_rad, math.radians(0.5))
    e = cfg.envelope
    assert e.enabled and math.isclose(e.yaw_max_rad, math.radians(5))
    assert e.roll_pitch_rate_max_rad_s == 0.5 and e.rotor_step_max_rad_s == 100
    assert (cfg.slack.l1_weight, cfg.slack.quadratic_weight) == (1e4, 1e6)
    assert cfg.solver == "daqp" and cfg.daqp.iter_limit == 1000
    assert cfg.piqp.kkt_solver == "sparse_multistage" and cfg.piqp.input_scale == 0.01
    with pytest.raises(FrozenInstanceError):
        cfg.horizon = 3  # type: ignore[misc]


def test_paper_preset_restores_the_papers_mpc():
    base = load_controller_config()
    paper = load_controller_config(preset="paper")
    assert base.envelope.enabled and not paper.envelope.enabled
    assert base.offset_free.enabled and not paper.offset_free.enabled
    assert paper.offset_free.disturbance_time_constant_s == 1.0
    assert paper.bounds == base.bounds and paper.r_diag == base.r_diag
    assert paper.horizon == base.horizon and paper.solver == base.solver
    assert paper.piqp == base.piqp and paper.daqp == base.daqp


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"controller\.toml: file not found"):
        load_controller_config(tmp_path)


def test_unknown_preset(tmp_path):
    with pytest.raises(ConfigError, match=r"controller\.toml: presets\.fast: unknown preset"):
        load_controller_config(preset="fast")


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("horizon = 10", "horizon = 10\nhorizn = 3", r"horizn: unknown key"),
        ("enabled = true", "enabled = true\nyaw_deg = 4", r"envelope\.yaw_deg: unknown key"),
        ("horizon = 10", "horizon = 'ten'", r"horizon: expected an integer"),
        ("enabled = true", "enabled = 1", r"envelope\.enabled: expected true or false"),
        ('controller = "mpc"', 'controller = "pid"', r"controller: 'pid' is not one of"),
        ("horizon = 10", "horizon = 0", r"horizon: 0 ticks out of range \(must be >= 1\)"),
        ("horizon = 10", "horizon = 10\ndt_s = 0.2", r"dt_s: unknown key"),
        (
            "q_diag = [1000.0, 1.0, 1000.0,",
            "q_diag = [1000.0,",
            r"q_diag: expected 26 elements, got 24",
        ),
        ("r_diag = [0.0001,", "r_diag = [0.0,", r"r_diag\[0\]: 0.0 \(rad/s\)\^-2 out of range"),
        ("max_iter = 100", "max_iter = 0", r"piqp\.max_iter: 0 iterations out of range"),
        (
            "bound_tightening_deg = 0.5",
            "bound_tightening_deg = 2.5",
            r"bound_tightening_deg: 2.5 deg must be below half the narrowest",
        ),
        ('kkt_solver = "sparse_multistage"', 'kkt_solver = "qr"', r"piqp\.kkt_solver"),
        ('solver = "daqp"', 'solver = "osqp"', r"solver: 'osqp' is not one of \['daqp', 'piqp'\]"),
        (
            "disturbance_time_constant_s = 1.0",
            "disturbance_time_constant_s = 0.0",
            r"offset_free\.disturbance_time_constant_s: 0.0 s out of range",
        ),
        (
            "cable_band_widening_deg = 2.0",
            "cable_band_widening_deg = -1.0",
            r"cable_band_widening_deg: -1.0 deg out of range",
        ),
        ("iter_limit = 1000", "iter_limit = 0", r"daqp\.iter_limit: 0 iterations out of range"),
        ("primal_tol = 1.0e-9", "primal_tol = -1.0", r"daqp\.primal_tol: -1.0 out of range"),
        ("l1_weight = 1.0e4", "l1_weight = 1.0e4\nl1 = 3", r"slack\.l1: unknown key"),
    ],
)
def test_bad_values_name_file_and_field(tmp_path, old, new, pattern):
    directory = write(tmp_path, edited(old, new))
    with pytest.raises(ConfigError) as info:
        load_controller_config(directory)
    message = str(info.value)
    assert str(tmp_path / "controller.toml") in message
    assert re.search(pattern, message), message


def test_missing_key_names_field(tmp_path):
    directory = write(tmp_path, edited("horizon = 10", ""))
    with pytest.raises(ConfigError, match=r"controller\.toml: horizon: missing required key"):
        load_controller_config(directory)


def test_bounds_come_from_bounds_toml_only(tmp_path):
    cfg = load_controller_config()
    assert cfg.bounds == load_bounds()
    text = SOURCE.replace("[envelope]", "[bounds]\npayload_x_min_m = -0.5\n\n[envelope]", 1)
    with pytest.raises(ConfigError, match=r"controller\.toml: bounds: unknown key"):
        load_controller_config(write(tmp_path, text))


def test_bad_bounds_toml_names_bounds_file_and_field(tmp_path):
    bad = BOUNDS_SOURCE.replace("alpha_max_deg = 92.0", "alpha_max_deg = 87.0", 1)
    assert bad != BOUNDS_SOURCE
    with pytest.raises(ConfigError) as info:
        load_controller_config(write(tmp_path, SOURCE, bad))
    message = str(info.value)
    assert str(tmp_path / "bounds.toml") in message
    assert re.search(r"alpha_min_deg must be below", message), message


def test_tightening_is_checked_against_bounds_toml(tmp_path):
    narrow = BOUNDS_SOURCE.replace("alpha_max_deg = 92.0", "alpha_max_deg = 88.8", 1)
    assert narrow != BOUNDS_SOURCE
    with pytest.raises(ConfigError) as info:
        load_controller_config(write(tmp_path, SOURCE, narrow))
    message = str(info.value)
    assert str(tmp_path / "controller.toml") in message
    assert re.search(r"bound_tightening_deg: 0.5 deg must be below half", message), message


def test_bad_preset_value_is_validated(tmp_path):
    directory = write(tmp_path, SOURCE + "\n[presets.short]\nhorizon = -1\n")
    with pytest.raises(ConfigError, match=r"controller\.toml: horizon: -1 ticks out of range"):
        load_controller_config(directory, preset="short")


def test_controller_names_are_the_wire_names():
    from typing import get_args, get_type_hints

    from flight.config import ControllerSettings
    from messages.dialect import CONTROLLER_IDS

    names = get_args(get_type_hints(ControllerSettings)["controller"])
    assert sorted(names) == sorted(CONTROLLER_IDS)
