"""The inner loop under the MPC (flight/inner_loop.py), without a bus.

Checked against independent truths: on the linear model the plan it tracks is the MPC's own
ZOH prediction (flight.linearize.discretize at each step), so an undisturbed vehicle gets
exactly the plan's move; its gain is the DARE's (a stable closed loop at the inner period);
off the model it flies the simulator's plant where held rotor speeds do not: the 1 m step
start with quad inertia x1.2 diverges held and tracks to millimetres cascaded.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.estimator import paper_state
from flight.inner_loop import InnerLoop, lagged_inner_gain
from flight.laws import build_laws
from flight.linearize import discrete_model, discretize
from flight.observer import rate_rows
from flight.run import build_inner_loop, laws_config
from ground.trajectories import Spiral
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()
TIMING = load_timing()
CFG = load_controller_config()
HELD = load_controller_config(preset="held")
DM = discrete_model(VEHICLE, TIMING.control_period_s)


def make_loop(dm=DM, period_s=None) -> InnerLoop:
    s = CFG.inner_loop
    return InnerLoop(
        dm,
        period_s or TIMING.actuator_period_s,
        TIMING.control_period_s,
        s.q_diag,
        s.r_diag,
        s.max_correction_rad_s,
        VEHICLE.rotor_speed_min,
        VEHICLE.rotor_speed_max,
    )


def test_plan_is_the_models_zoh_prediction_and_on_it_the_move_is_the_plans():
    loop = make_loop()
    rng = np.random.default_rng(3)
    x0 = DM.trim.x + rng.normal(0, 0.01, 26)
    u0 = DM.trim.u + rng.normal(0, 20, 8)
    d = rng.normal(0, 0.05, 13)
    loop.start_tick(x0, u0, d)
    h = TIMING.actuator_period_s
    inputs = np.hstack([DM.Bc, rate_rows(26)])
    for j in (0, 1, 7, loop.steps - 1):
        a, b = discretize(DM.Ac, inputs, j * h) if j else (np.eye(26), np.zeros((26, 21)))
        expected = DM.trim.x + a @ (x0 - DM.trim.x) + b @ np.concatenate([u0 - DM.trim.u, d])
        np.testing.assert_allclose(loop.nominal(j), expected, atol=1e-12)
        np.testing.assert_array_equal(loop.command(loop.nominal(j), j), u0)
    # the full period's plan is the MPC model's next state (the A, B of the tick)
    a_t, b_t = discretize(DM.Ac, inputs, TIMING.control_period_s)
    end = DM.trim.x + a_t @ (x0 - DM.trim.x) + b_t @ np.concatenate([u0 - DM.trim.u, d])
    np.testing.assert_allclose(DM.A, a_t, atol=1e-10)  # the MPC's own model
    last = loop.nominal(loop.steps - 1)
    step_a, step_b = discretize(DM.Ac, inputs, h)
    after = step_a @ (last - DM.trim.x) + step_b @ np.concatenate([u0 - DM.trim.u, d])
    np.testing.assert_allclose(DM.trim.x + after, end, atol=1e-10)


def test_gain_stabilises_the_model_at_the_inner_period_and_corrections_are_bounded():
    loop = make_loop()
    a, b = discretize(DM.Ac, DM.Bc, loop.period_s)
    assert np.max(np.abs(np.linalg.eigvals(a - b @ loop.gain))) < 1.0
    loop.start_tick(DM.trim.x, DM.trim.u)
    tilted = DM.trim.x.copy()
    tilted[12] += 0.3  # theta1 0.3 rad off the plan: a large correction, clipped
    u = loop.command(tilted, 3)
    assert np.max(np.abs(u - DM.trim.u)) <= CFG.inner_loop.max_correction_rad_s + 1e-9
    assert np.all(u >= VEHICLE.rotor_speed_min) and np.all(u <= VEHICLE.rotor_speed_max)
    assert not np.array_equal(u, DM.trim.u)
    nan_state = DM.trim.x.copy()
    nan_state[0] = np.nan
    np.testing.assert_array_equal(loop.command(nan_state, 4), DM.trim.u)  # the plan's move
    # the tick's mean: its own move (step 0) and the two sent since
    np.testing.assert_allclose(loop.applied_mean(), (2 * DM.trim.u + u) / 3)


def test_bad_use_is_refused():
    with pytest.raises(ValueError, match="does not divide"):
        make_loop(period_s=0.03)
    loop = make_loop()
    assert not loop.active and loop.applied_mean() is None
    with pytest.raises(RuntimeError, match="no tick"):
        loop.command(DM.trim.x, 1)
    loop.start_tick(DM.trim.x, DM.trim.u)
    with pytest.raises(ValueError, match="outside"):
        loop.command(DM.trim.x, loop.steps)
    loop.clear()
    assert not loop.active


def fly_step_start(inner: bool, inertia: float, duration_s: float = 12.0) -> tuple:
    """The paper's 1 m step start (spiral from (1, 0, 0), payload at the origin) on the
    simulator's plant with quad inertia x ``inertia``, the default MPC at 5 Hz, rotor commands
    every actuator period: the inner loop's or the tick's held. (divergence or None, RMSE of
    the last 5 s against the clipped reference in m)."""
    sim_cfg = load_sim_config()
    sim_cfg = dataclasses.replace(
        sim_cfg, plant=dataclasses.replace(sim_cfg.plant, quad_inertia=(inertia,) * 3)
    )
    plant = Plant(VEHICLE, sim_cfg)
    # the MPC with the paper's bands (held preset's; its inner loop is this test's): the
    # default's safety rows let the cables swing wider in the step, which settles past 12 s
    # (13.6 mm over 7-12 s; the 30 s flight ends at 2.4 mm, bench/robustness.py --cascade)
    law_cfg = laws_config(dataclasses.replace(CFG, safety=HELD.safety), TIMING)
    law = build_laws(DM, law_cfg, VEHICLE)["mpc"]
    loop = build_inner_loop(DM, CFG, TIMING, VEHICLE)  # as tandem-fc builds it
    reference = Spiral(duration_s=duration_s).sample
    u_prev, errors = plant.trim_rotor_speeds.copy(), []

    def measured():
        s = plant.published_state()
        return paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates,
                           s.payload_pos, s.payload_vel)  # fmt: skip

    for k in range(round(duration_s / TIMING.control_period_s)):
        x = measured()
        x_plan = loop.plan_state(x) if inner else None  # the tube nominal, as the fc
        u0 = law.control(x, reference, k * TIMING.control_period_s, u_prev, x_plan).u
        first = loop.start_tick(x if x_plan is None else x_plan, u0, law.disturbance(), x=x)
        for j in range(loop.steps):
            plant.set_rotor_speeds((loop.command(measured(), j) if j else first) if inner else u0)
            divergence = plant.advance(loop.period_s)
            if divergence is not None:
                return divergence.reason, float("inf")
            s = plant.state()
            ref = np.array(reference(s.time_s)[0])
            ref[0] = max(ref[0], CFG.bounds.payload_x_min_m)
            if s.time_s > duration_s - 5.0:
                errors.append(s.payload_pos - ref)
        u_prev = loop.applied_mean() if inner else u0
    return None, float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))


def test_inner_loop_flies_the_step_start_that_held_rotor_speeds_cannot_with_inertia_x1_2():
    held_divergence, held_rmse = fly_step_start(inner=False, inertia=1.2)
    cascade_divergence, cascade_rmse = fly_step_start(inner=True, inertia=1.2)
    assert held_divergence is not None or held_rmse > 0.1  # measured: ~4 m off (issue 21)
    assert cascade_divergence is None and cascade_rmse < 0.01  # measured: 3 mm


def _real_time_loop_radius(gain, held_gain, rotor_gain, lag_s, plant_lag_s, h) -> float:
    """Spectral radius of the linear model in real time (each command held from one inner
    period after its state), with rotors of ``plant_lag_s`` (0: none), flown by
    ``u = -gain x - rotor_gain w - held_gain u_held``, w the loop's rotor estimate (its
    commands through ``lag_s``) as :class:`InnerLoop` keeps it."""
    n, m = 26, 8
    if plant_lag_s:
        ac = np.zeros((n + m, n + m))
        ac[:n, :n], ac[:n, n:], ac[n:, n:] = DM.Ac, DM.Bc, -np.eye(m) / plant_lag_s
        bc = np.zeros((n + m, m))
        bc[n:] = np.eye(m) / plant_lag_s
        a, b = discretize(ac, bc, h)
    else:
        a, b = discretize(DM.Ac, DM.Bc, h)
    p = a.shape[0]  # state [plant, rotor estimate (8), command held (8)]
    big = np.zeros((p + 2 * m, p + 2 * m))
    big[:p, :p], big[:p, p + m :] = a, b
    e = np.exp(-h / lag_s)
    big[p : p + m, p : p + m], big[p : p + m, p + m :] = e * np.eye(m), (1 - e) * np.eye(m)
    gains = np.zeros((m, p + 2 * m))
    gains[:, :n], gains[:, p : p + m] = gain, rotor_gain
    if held_gain is not None:
        gains[:, p + m :] = held_gain
    drive = np.zeros((p + 2 * m, m))
    drive[p + m :] = np.eye(m)
    return float(np.max(np.abs(np.linalg.eigvals(big - drive @ gains))))


def test_in_real_time_the_gain_knows_the_command_is_held_a_period():
    """Real time: a command takes effect one inner period after its state. The gain is
    designed with that delay (the command in effect until then is a state it feeds back):
    with the stiff payload loop real time broke (session 13: 15-24 mm on the nominal spiral)
    the lockstep gain is unstable on the lag-free plant in real time, this one is stable from
    0 to 60 ms of motor lag; the lockstep loop's gain is unchanged."""
    q = np.array(CFG.inner_loop.q_diag, float)
    q[2] = 1e5  # payload y
    r, lag, h = np.array(CFG.inner_loop.r_diag, float), 0.06, TIMING.actuator_period_s
    loops = {
        delay: InnerLoop(
            DM, h, TIMING.control_period_s, q, r, 200.0, VEHICLE.rotor_speed_min,
            VEHICLE.rotor_speed_max, rotor_lag_s=lag, command_delay_steps=delay,
        )
        for delay in (0, 1)
    }  # fmt: skip
    lockstep, real_time = loops[0], loops[1]
    want = lagged_inner_gain(DM, h, q, r, lag)
    assert np.array_equal(np.hstack([lockstep.gain, lockstep._rotor_gain]), want)
    assert lockstep._held_gain is None and real_time._held_gain.shape == (8, 8)
    radius = _real_time_loop_radius(lockstep.gain, None, lockstep._rotor_gain, lag, 0.0, h)
    assert radius > 1.05
    for plant_lag_s in (0.0, 0.02, 0.04, 0.06):
        gains = real_time.gain, real_time._held_gain, real_time._rotor_gain
        assert _real_time_loop_radius(*gains, lag, plant_lag_s, h) < 1.0
