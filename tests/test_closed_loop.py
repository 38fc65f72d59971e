"""Closed loop, 30 s, plant = the paper's nonlinear model (RK4 1 kHz, inputs held 0.2 s).

Issue 2, acceptance item 5: the paper's headline (MPC with our envelope flies the 1 m step
start of the spiral, clipped LQR does not), the bounds on a blended figure-eight, and the
paper-only constraint set diverging.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.horizon import reference_horizon
from flight.linearize import discrete_model
from flight.lqr import LqrController
from flight.model import PaperModel
from flight.mpc import MpcController
from flight.offline import fly
from ground.trajectories import Blended, Figure8, Spiral, clip_to_bounds

pytestmark = pytest.mark.slow
DURATION_S = 30.0
DT_S = load_timing().control_period_s  # controller period Ts (timing.toml)


@pytest.fixture(scope="module")
def setup():
    vehicle = load_vehicle()
    cfg = load_controller_config()
    dm = discrete_model(vehicle, DT_S)
    return vehicle, cfg, dm, PaperModel(vehicle)


def run(setup, kind, traj, preset=None, cfg=None):
    vehicle, default_cfg, dm, plant = setup
    cfg = cfg or default_cfg
    if preset is not None:
        cfg = load_controller_config(preset=preset)
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    if kind == "mpc":
        ctrl = MpcController(dm, cfg, lo, hi)
    else:
        ctrl = LqrController(dm, cfg.q_diag, cfg.r_diag, lo, hi)
    x0 = dm.trim.x.copy()  # paper start: payload at rest at the origin, quads at trim
    x0[[0, 1, 2, 3, 4, 5]] = 0.0
    return fly(plant, ctrl, x0, traj.sample, DURATION_S, DT_S, dm.trim.x, dm.trim.u)


def test_reference_horizon_is_trim_with_the_payload_path(setup):
    _, cfg, dm, _ = setup
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1)
    ref = reference_horizon(traj.sample, 2.0, cfg.horizon, DT_S, dm.trim.x)
    assert ref.shape == (cfg.horizon + 1, 26)
    t = 2.0 + DT_S * np.arange(cfg.horizon + 1)
    w = 2 * np.pi / 20.0
    np.testing.assert_allclose(ref[:, 0], np.cos(w * t), atol=1e-12)
    np.testing.assert_allclose(ref[:, 3], w * np.cos(w * t), atol=1e-12)  # y velocity
    np.testing.assert_allclose(ref[:, 4], 0.1 * t, atol=1e-12)
    np.testing.assert_array_equal(ref[:, 6:], np.tile(dm.trim.x[6:], (cfg.horizon + 1, 1)))


def test_mpc_flies_the_spiral_from_the_paper_start(setup):
    vehicle, cfg, dm, _ = setup
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1, duration_s=DURATION_S)
    log = run(setup, "mpc", traj)
    assert log.diverged_at_s is None
    assert log.t_s[-1] == pytest.approx(DURATION_S)
    assert np.all(np.isfinite(log.states))
    ref = clip_to_bounds(traj.sample(log.t_s)[0], x_min_m=cfg.bounds.payload_x_min_m)
    last = log.t_s >= DURATION_S - 10.0
    err = log.payload_position[last] - ref[last]
    rmse = math.sqrt(np.mean(np.sum(err**2, axis=1)))
    assert rmse <= 0.01
    assert log.inputs.min() >= vehicle.rotor_speed_min
    assert log.inputs.max() <= vehicle.rotor_speed_max
    steps = np.diff(np.vstack([dm.trim.u, log.inputs]), axis=0)
    assert np.abs(steps).max() <= cfg.envelope.rotor_step_max_rad_s + 1e-9
    assert not any(r.fallback for r in log.results)
    # the 1 m step really is large: the per-tick change bound is active
    assert np.abs(steps).max() > cfg.envelope.rotor_step_max_rad_s - 1e-6


def test_clipped_lqr_diverges_from_the_paper_start(setup):
    vehicle, _, _, _ = setup
    log = run(setup, "lqr", Spiral(duration_s=DURATION_S))
    assert log.diverged_at_s is not None and log.diverged_at_s <= 2.0
    assert log.divergence_reason in ("tilt > 80 deg", "|beta| > 85 deg")
    # it saturates: the rotor bounds are what it cannot respect
    assert log.inputs.min() == vehicle.rotor_speed_min or log.inputs.max() == 700.0


def test_blended_figure_eight_keeps_every_bound_at_every_millisecond(setup):
    _, cfg, _, _ = setup
    b = cfg.bounds
    traj = Blended(Figure8(size_m=1.0, period_s=20.0, duration_s=DURATION_S), (0, 0, 0), 5.0)
    # The MPC keeps the bands it is given: here bounds.toml's own (the robust default widens
    # the QP's bands by cable_band_widening_deg and is judged by config/limits.toml instead).
    mpc = run(setup, "mpc", traj, cfg=dataclasses.replace(cfg, cable_band_widening_deg=0.0))
    assert mpc.diverged_at_s is None and mpc.t_s[-1] == pytest.approx(DURATION_S)
    ang = np.degrees(mpc.cable_angles)
    alpha, beta1, beta2 = ang[:, [0, 2]], ang[:, 1], ang[:, 3]
    tol = 0.1
    assert mpc.payload_position[:, 0].min() >= b.payload_x_min_m - 1e-3
    assert alpha.min() >= b.alpha_min_deg - tol and alpha.max() <= b.alpha_max_deg + tol
    assert beta1.min() >= b.beta_abs_min_deg - tol and beta1.max() <= b.beta_abs_max_deg + tol
    assert -beta2.max() >= b.beta_abs_min_deg - tol and -beta2.min() <= b.beta_abs_max_deg + tol
    # the bound is really approached (the reference goes to x = -1)
    assert mpc.payload_position[:, 0].min() < b.payload_x_min_m + 0.01

    lqr = run(setup, "lqr", traj)
    assert lqr.payload_position[:, 0].min() <= b.payload_x_min_m - 0.3


def test_paper_constraints_alone_diverge_from_the_paper_start(setup):
    log = run(setup, "mpc", Spiral(duration_s=DURATION_S), preset="paper")
    assert log.diverged_at_s is not None and log.diverged_at_s < DURATION_S
    assert all(np.all(np.isfinite(r.u)) for r in log.results)
