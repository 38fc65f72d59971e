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


def test_observer_learns_measured_states_at_any_interval():
    """Real time: states 190-215 ms apart (not the 0.2 s tick), each observed against the
    model's prediction from the last with the estimate: the estimate converges at
    exp(-interval / tau) per state, as the tick-by-tick update does at its own dt."""
    tau = 1.0
    obs = DisturbanceObserver(DM, time_constant_s=tau, max_innovation=5.0)
    truth = DisturbanceObserver(DM, time_constant_s=tau, max_innovation=5.0)
    rng = np.random.default_rng(4)
    truth.estimate = d_true = rng.normal(0.0, 0.2, 13)
    x = DM.trim.x.copy()
    u = DM.trim.u + 3.0 * np.sin(np.arange(8))
    error = np.abs(d_true).max()
    for _ in range(30):
        interval_s = rng.integers(190_000, 215_000) * 1e-6
        x_next = truth.predict(x, u, interval_s)  # the plant: the model with d_true
        est = obs.observe(x_next, obs.predict(x, u, interval_s), interval_s)
        error *= np.exp(-interval_s / tau)
        np.testing.assert_allclose(np.abs(est - d_true).max(), error, rtol=1e-6, atol=1e-12)
        x = x_next
    x_bad = x.copy()
    x_bad[3] = np.nan
    assert np.array_equal(obs.observe(x_bad, x, 0.2), est)  # skipped
    obs.observe(x + 10.0, x, 0.2)  # not a constant disturbance: a restart
    assert obs.restarts == 1 and not np.any(obs.estimate)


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


# ------------------------------------------------------- the target inside the cable bands
def _band_target():
    from flight.laws import target_band

    return SteadyStateTarget(DM, CFG.q_diag, CFG.r_diag, band=target_band(DM, CFG))


def _cost(dx, du):
    w = np.asarray(CFG.q_diag)[ANGLES]
    return float(dx[ANGLES] @ (w * dx[ANGLES]) + du @ (np.asarray(CFG.r_diag) * du))


def _band_entries(dx):
    from flight.mpc import ALPHA1, ALPHA2, BETA1, BETA2

    return dx[[ALPHA1, BETA1, ALPHA2, BETA2]]


def test_an_in_band_target_is_the_least_norm_one_bit_for_bit():
    plain, banded = SteadyStateTarget(DM, CFG.q_diag, CFG.r_diag), _band_target()
    d = np.random.default_rng(2).normal(0.0, 0.05, 13)
    for a, b in zip(plain.solve(d), banded.solve(d), strict=True):
        assert np.array_equal(a, b)
    assert not np.any(banded.excess)


def test_a_target_outside_the_band_uses_the_other_freedoms_when_it_can():
    """Quad mass x1.1 (the estimate an in-process hover converges to): the least-norm rest
    point puts beta 18 deg off trim, far outside the band; the banded one is still a rest
    point, with beta at the band's edge (excess < 0.01 deg), and dearer."""
    d = np.zeros(13)
    d[[2, 3, 4, 8, 9]] = [-0.7512, 0.0179, 0.1112, -0.0179, -0.1112]
    plain, banded = SteadyStateTarget(DM, CFG.q_diag, CFG.r_diag), _band_target()
    dx0, du0 = plain.solve(d)
    dx, du = banded.solve(d)
    band = banded.band
    assert np.degrees(np.max(np.abs(_band_entries(dx0)))) > 15.0
    bd = disturbance_input_matrix(DM)
    np.testing.assert_allclose(DM.A @ dx + DM.B @ du + bd @ d, dx, atol=1e-10)
    inside = _band_entries(dx) - _band_entries(banded.excess)
    assert np.all(inside >= band.lower - 1e-12) and np.all(inside <= band.upper + 1e-12)
    assert np.degrees(np.max(np.abs(banded.excess))) < 0.01
    assert _cost(dx, du) > _cost(dx0, du0)


def test_a_lateral_force_on_the_payload_needs_tilted_cables_the_excess_says_how_much():
    """0.3 N on the 0.2 kg payload along y: no rest point inside the alpha band (the cables
    must tilt by ~F / (m_P g) = 8.8 deg); the target holds the payload and ``excess`` is the
    part of alpha beyond the band, on the alpha entries only."""
    from flight.mpc import ALPHA1, ALPHA2

    banded = _band_target()
    d = np.zeros(13)
    d[1] = 0.3 / 0.2  # m/s^2 on the payload's y
    dx, du = banded.solve(d)
    bd = disturbance_input_matrix(DM)
    np.testing.assert_allclose(DM.A @ dx + DM.B @ du + bd @ d, dx, atol=1e-10)
    tilt = np.degrees(dx[[ALPHA1, ALPHA2]])
    np.testing.assert_allclose(tilt, -np.degrees(0.3 / (0.2 * 9.81)), rtol=0.05)
    edge = np.degrees(banded.band.lower[[0, 2]])
    np.testing.assert_allclose(np.degrees(banded.excess[[ALPHA1, ALPHA2]]), tilt - edge, atol=1e-6)
    assert np.count_nonzero(banded.excess) == 2


def test_a_target_margin_beyond_half_the_band_is_refused(tmp_path):
    import re
    import shutil

    import pytest

    from common.config import ConfigError
    from flight.config import load_controller_config as load

    root = __import__("pathlib").Path(__file__).resolve().parent.parent / "config"
    directory = tmp_path / "config"
    shutil.copytree(root, directory, ignore=shutil.ignore_patterns("keys"))
    path = directory / "controller.toml"
    path.write_text(
        re.sub(r"(?m)^target_band_margin_deg = \S+", "target_band_margin_deg = 4.0",
               path.read_text())
    )  # fmt: skip
    with pytest.raises(ConfigError, match=r"controller\.toml.*target_band_margin_deg: 4\.0 deg"):
        load(directory)
