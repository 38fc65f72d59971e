"""Offset-free MPC parts against closed forms: the target is a fixed point of the disturbed
model, the observer recovers a constant disturbance of a linear plant exactly."""

from __future__ import annotations

import numpy as np

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model
from flight.observer import DisturbanceObserver, disturbance_input_matrix
from flight.target import ANGLES, SteadyStateTarget

DM = discrete_model(load_vehicle(), load_timing().control_period_s)
CFG = load_controller_config()


def test_target_is_a_rest_point_of_the_disturbed_model():
    target = SteadyStateTarget(DM, CFG.q_diag, CFG.r_diag)
    bd = disturbance_input_matrix(DM)
    rng = np.random.default_rng(1)
    for _ in range(5):
        d = rng.normal(0.0, 0.5, 13)
        dx, du = target.solve(d)
        np.testing.assert_allclose(DM.A @ dx + DM.B @ du + bd @ d, dx, atol=1e-12)
        others = np.setdiff1d(np.arange(26), ANGLES)
        assert np.all(dx[others] == 0.0)  # at rest, payload where the reference puts it


def test_payload_weight_error_needs_more_thrust_and_no_tilt_change():
    """A payload heavier by dm pulls down by dm g: the target adds symmetric thrust."""
    target = SteadyStateTarget(DM, CFG.q_diag, CFG.r_diag)
    d = np.zeros(13)
    d[2] = -0.5  # m/s^2 on the payload's z
    dx, du = target.solve(d)
    assert np.all(du > 0.1)  # every rotor speeds up
    np.testing.assert_allclose(du[:4], du[4:], rtol=1e-6)  # both quads alike (symmetry)


def test_observer_recovers_a_constant_disturbance_of_the_linear_plant():
    tau = 1.0
    obs = DisturbanceObserver(DM, time_constant_s=tau, max_innovation=5.0)
    bd = disturbance_input_matrix(DM)
    d_true = np.random.default_rng(2).normal(0.0, 0.2, 13)
    x = DM.trim.x.copy()
    u = DM.trim.u + 3.0 * np.sin(np.arange(8))
    errors = []
    for _ in range(40):
        est = obs.update(x, u)
        errors.append(np.abs(est - d_true).max())
        x = DM.trim.x + DM.A @ (x - DM.trim.x) + DM.B @ (u - DM.trim.u) + bd @ d_true
    # first-order convergence at exp(-dt/tau) per tick, from the first pair of ticks on
    rate = np.exp(-DM.dt_s / tau)
    expected = np.abs(d_true).max() * rate ** np.arange(40)
    np.testing.assert_allclose(errors, expected, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(obs.model_disturbance(), bd @ obs.estimate)


def test_observer_restarts_on_a_gap_and_skips_non_finite_states():
    obs = DisturbanceObserver(DM, time_constant_s=1.0, max_innovation=5.0)
    x, u = DM.trim.x.copy(), DM.trim.u.copy()
    obs.update(x, u)
    far = x.copy()
    far[1] += 50.0  # 50 m/s payload speed in one tick: not a constant disturbance
    assert np.all(obs.update(far, u) == 0.0) and obs.restarts == 1
    bad = x.copy()
    bad[3] = np.nan
    assert np.all(np.isfinite(obs.update(bad, u)))
