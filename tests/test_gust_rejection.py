"""Gust rejection of the cascaded default (issue 21): the force observer and the inner loop's
rotor-lag gain and tube without a bus, and a gust flight on a real lockstep stack.

Checked against independent truths: the observer recovers a constant body force exactly on
the linear model it predicts with (and nothing a force cannot do); the lag-designed gain's
closed loop with the loop's own rotor estimate is stable on plants with no lag and a 60 ms
lag, where the lag-free gain with the same weights is not; the tube nominal restarts past its
bound; and on the stack an 8 s hover in 0.1 N gusts stays within a bound the cascade before
this change (main 4052ca9: 72 mm, in process) did not.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.force_observer import ForceObserver, force_map
from flight.inner_loop import InnerLoop, inner_gain, lagged_inner_gain
from flight.linearize import discrete_model, discretize
from flight.model import PaperModel
from flight.observer import rate_rows
from flight.run import build_inner_loop, laws_config
from tests.sil import Node, gcs, make_config_dir, summary_of, wait_heard

VEHICLE = load_vehicle()
TIMING = load_timing()
CFG = load_controller_config()
DM = discrete_model(VEHICLE, TIMING.control_period_s)
H = TIMING.actuator_period_s


def test_force_map_is_newtons_law_at_trim():
    """A payload force F gives the payload F / m_P at first, whatever the cables do; a force
    along a cable on quad and payload in opposite directions moves nothing (rank 7)."""
    g = force_map(DM, VEHICLE)
    payload_y = np.zeros(9)
    payload_y[7] = 1.0
    assert g[1] @ payload_y == pytest.approx(1.0 / VEHICLE.payload_mass)
    assert np.linalg.matrix_rank(g, tol=1e-9) == 7
    payload = DM.trim.x[[0, 2, 4]]
    quads = PaperModel(VEHICLE).quad_positions(DM.trim.x)
    along = (quads[0] - payload) / np.linalg.norm(quads[0] - payload)
    pull = np.concatenate([along, np.zeros(3), -along])  # quad 1 pulled out, payload in
    np.testing.assert_allclose(g @ pull, 0.0, atol=1e-9)


def test_observer_recovers_a_constant_force_on_its_own_model():
    """The linear model at the inner period with a constant 0.05 N on the payload (y) and
    0.03 N on quad 2 (x): the estimate's effect G F converges to the true one; a torque-like
    error (on the attitude rows only) leaves it near zero (what the roll it causes does to
    the cables within one step: 3e-4 of it)."""
    obs = ForceObserver(DM, VEHICLE, H, 0.05)
    n, m = DM.Bc.shape
    a, b = discretize(DM.Ac, np.hstack([DM.Bc, rate_rows(n)]), H)
    force = np.zeros(9)
    force[7], force[3] = 0.05, 0.03
    d_true = obs.force_map @ force
    x, u = DM.trim.x.copy(), DM.trim.u.copy()
    base = np.zeros(13)
    rng = np.random.default_rng(2)
    for _ in range(200):
        obs.update(x, base)
        u = DM.trim.u + rng.normal(0, 5.0, 8)  # any command: the model knows its effect
        obs.sent(u)
        x = DM.trim.x + a @ (x - DM.trim.x) + b @ np.concatenate([u - DM.trim.u, d_true])
    obs.update(x, base)
    np.testing.assert_allclose(obs.excess, d_true, atol=1e-6)
    torque = np.zeros(13)
    torque[5] = 0.5  # phi1's row: no force does that
    obs.reset()
    x = DM.trim.x.copy()
    for _ in range(50):
        obs.update(x, base)
        obs.sent(DM.trim.u)
        x = DM.trim.x + a @ (x - DM.trim.x) + b[:, m:] @ torque
    obs.update(x, base)
    assert np.max(np.abs(obs.excess)) < 1e-3 * torque[5]


def _closed_loop_radius(gain_x, gain_w, lag_design_s, plant_lag_s):
    """Spectral radius of the linear model with first-order rotors of ``plant_lag_s`` (0: none)
    under u = -Kx x - Kw w_hat, w_hat the loop's own rotor estimate (its commands through
    ``lag_design_s``)."""
    n, m = DM.Bc.shape
    if plant_lag_s > 0:
        ac = np.zeros((n + m, n + m))
        ac[:n, :n], ac[:n, n:], ac[n:, n:] = DM.Ac, DM.Bc, -np.eye(m) / plant_lag_s
        bc = np.zeros((n + m, m))
        bc[n:] = np.eye(m) / plant_lag_s
    else:
        ac, bc = DM.Ac, DM.Bc
    a, b = discretize(ac, bc, H)
    p = a.shape[0]
    kx = np.zeros((m, p))
    kx[:, :n] = gain_x
    kw = np.zeros((m, m)) if gain_w is None else gain_w
    lag = np.exp(-H / lag_design_s) if lag_design_s else 0.0
    cl = np.zeros((p + m, p + m))
    cl[:p, :p], cl[:p, p:] = a - b @ kx, -b @ kw
    cl[p:, :p], cl[p:, p:] = -(1 - lag) * kx, lag * np.eye(m) - (1 - lag) * kw
    return float(np.max(np.abs(np.linalg.eigvals(cl))))


def test_a_gain_designed_with_rotor_lag_holds_where_the_lag_free_one_does_not():
    s = CFG.inner_loop
    assert s.rotor_lag_s > 0
    k = lagged_inner_gain(DM, H, s.q_diag, s.r_diag, s.rotor_lag_s)
    k0 = inner_gain(DM, H, s.q_diag, s.r_diag)
    for plant_lag in (0.0, 0.04, 0.06):
        assert _closed_loop_radius(k[:, :26], k[:, 26:], s.rotor_lag_s, plant_lag) < 1.0
    assert _closed_loop_radius(k0, None, 0.0, 0.0) < 1.0
    assert _closed_loop_radius(k0, None, 0.0, 0.06) > 1.0  # measured 1.007


def test_the_mpc_under_the_inner_loop_can_filter_its_disturbance_slower_and_held_keeps_its_own():
    """The fc's laws under the inner loop take ``[inner_loop] disturbance_time_constant_s``
    when set (the tube nominal follows the MPC's estimate); without the loop (held, paper) the config
    is the one loaded, so their bytes stay (tests/test_seams_identical.py)."""
    shipped = CFG.inner_loop.disturbance_time_constant_s
    assert shipped == 3.0 and CFG.offset_free.disturbance_time_constant_s == 1.0
    assert laws_config(CFG, TIMING).offset_free.disturbance_time_constant_s == shipped
    off = dataclasses.replace(
        CFG, inner_loop=dataclasses.replace(CFG.inner_loop, disturbance_time_constant_s=0.0)
    )
    assert laws_config(off, TIMING) is off  # 0: [offset_free]'s
    for preset in ("held", "paper"):
        cfg = load_controller_config(preset=preset)
        assert laws_config(cfg, load_timing(None, preset)) is cfg
        assert cfg.offset_free.disturbance_time_constant_s == 1.0


def test_tube_nominal_continues_the_plan_and_restarts_past_its_bound():
    loop = build_inner_loop(DM, CFG, TIMING, VEHICLE)
    assert loop.tube_reset_m == CFG.inner_loop.tube_reset_m > 0
    x = DM.trim.x.copy()
    assert loop.plan_state(x) is x or np.array_equal(loop.plan_state(x), x)  # before a tick
    u = DM.trim.u + 10.0
    first = loop.start_tick(x, u, np.zeros(13), x=x)
    np.testing.assert_allclose(first, u, atol=1e-6)  # on the plan: the plan's move
    end = loop.plan_state(x)  # the measured state is near: plan from the nominal's end
    assert not np.array_equal(end, x) and np.max(np.abs(end - x)) > 0
    far = x.copy()
    far[2] += 1.5 * loop.tube_reset_m
    loop.start_tick(end, u, np.zeros(13), x=x)
    assert np.array_equal(loop.plan_state(far), far) and loop.tube_resets == 1


def test_real_time_pairs_each_state_with_the_command_in_effect_before_it():
    loop = InnerLoop(
        DM, H, TIMING.control_period_s, CFG.inner_loop.q_diag, CFG.inner_loop.r_diag,
        200.0, 0.0, 700.0, observer=ForceObserver(DM, VEHICLE, H, 0.1),
        command_delay_steps=1,
    )  # fmt: skip
    seen = []
    loop.observer.sent = seen.append  # what the observer is told is in effect
    loop.start_tick(DM.trim.x, DM.trim.u + 1.0, None)  # the tick's move goes out, and ...
    first = loop.command(DM.trim.x, 0)  # ... the first state's command replaces it
    a = loop.command(DM.trim.x, 1)
    loop.command(DM.trim.x, 2)
    assert len(seen) == 3  # the move is not in the delay chain (tests/test_inner_loop_realtime)
    np.testing.assert_array_equal(seen[1], first)  # each command one step late
    np.testing.assert_array_equal(seen[2], a)
    nan = np.full(26, np.nan)
    loop.command(DM.trim.x + 0.01, 3)  # a pair under way ...
    assert loop.observer._last is not None
    loop.command(nan, 4)  # ... broken by a non-finite state: the next one starts a new pair
    assert loop.observer._last is None
    with pytest.raises(ValueError, match="command_delay_steps"):
        InnerLoop(DM, H, 0.2, CFG.inner_loop.q_diag, CFG.inner_loop.r_diag, 1.0, 0, 1,
                  command_delay_steps=2)  # fmt: skip


def test_a_hover_in_gusts_stays_within_a_bound_the_previous_cascade_missed(tmp_path):
    """8 s hover at the start point in 0.1 N gusts (seed 1) on a lockstep stack: RMSE below
    32 mm (28.0 mm with the payload y weight 1e5; 33.8 mm with 1e4; 72 mm before session 11's
    inner weights, on main 4052ca9), taut cables, nothing collides."""
    cfg = make_config_dir(
        tmp_path, **{"sim.toml": [(r"^gust_force_std_n = [^\s#]+", "gust_force_std_n = 0.1")]}
    )
    path = tmp_path / "hover.csv"
    path.write_text("t,x,y,z\n0,0,0,0\n8,0,0,0\n")
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
    try:
        assert wait_heard(cfg, ("sim", "fc"), 60), fc.log()
        s = summary_of(gcs(cfg, "fly", "csv", str(path), "--json"))
    finally:
        fc.stop()
        sim.stop()
    assert s["result"] == "completed", s
    assert s["rmse_clipped_last10_m"] < 0.032, s["rmse_clipped_last10_m"]
    assert s["safety"]["min_cable_tension_n"] > 0.5
