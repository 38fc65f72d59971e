"""The safety set as QP rows (flight/safety_rows.py) in the default MPC, without a bus.

Checked against independent truths: the rows' linearization against the nonlinear margins
and ground.safety's measurement of the same set; a QP started outside the set stays
feasible (slack) and DAQP and piqp agree on it; and in flight the default is no longer held
to the paper's bands: a gust flight (cascade, the simulator's plant) tilts the cables past
the bands the paper preset keeps while limits.toml's safety limits hold.
"""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.estimator import paper_state
from flight.laws import build_laws
from flight.linearize import discrete_model
from flight.model import X_INDEX
from flight.mpc import MpcController
from flight.run import build_inner_loop, laws_config
from flight.safety_rows import SafetyRows
from ground.flight_result import FlightSummary, Result, Safety
from ground.limits import load_limits, verdict
from ground.safety import safety_metrics
from ground.trajectories import Blended, Spiral
from messages.state import cable_angles
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()
TIMING = load_timing()
CFG = load_controller_config()
DM = discrete_model(VEHICLE, TIMING.control_period_s)
ROWS = SafetyRows(DM, VEHICLE, CFG.safety)
X_TRIM, U_TRIM = np.asarray(DM.trim.x), np.asarray(DM.trim.u)
N = CFG.horizon


def test_default_constrains_the_safety_set_and_the_presets_the_bands():
    assert CFG.safety.enabled
    for preset in ("paper", "held"):
        assert not load_controller_config(preset=preset).safety.enabled
    laws = build_laws(DM, CFG, VEHICLE)
    assert laws["mpc"].mpc.mpc.safety is not None
    # the target's cable angles within target_angle_span_deg, inside the QP's soft span
    band = laws["mpc"].mpc.target.band
    span = math.radians(CFG.safety.target_angle_span_deg)
    assert span < CFG.safety.cable_angle_span_rad
    assert band.lower == pytest.approx([-span] * 4) and band.upper == pytest.approx([span] * 4)


def test_margins_at_trim_are_the_vehicles_geometry():
    g = ROWS.margins(X_TRIM, U_TRIM)
    s = CFG.safety
    length = VEHICLE.cable_length
    assert g[0] == pytest.approx(math.sqrt(2) * length - s.quad_separation_min_m)
    assert g[1] == pytest.approx(length - s.cable_clearance_min_m)  # cables 90 deg apart
    trim_tension = (VEHICLE.payload_mass * VEHICLE.gravity) / math.sqrt(2)
    assert g[2] == g[3] == pytest.approx(trim_tension - s.cable_tension_min_n)
    assert g[6] == g[7] == pytest.approx(length / math.sqrt(2) - s.payload_below_min_m)


def _features(beta_deg=45.0, a_p=(0.0, 0.0, 0.0), tilts_deg=(0.0, 0.0, 0.0, 0.0)):
    """Features (11,): alpha 90 deg, beta1 = -beta2 = ``beta_deg``, roll/pitch of both quads
    ``tilts_deg`` (phi1, theta1, phi2, theta2), payload acceleration ``a_p`` m/s^2."""
    b = math.radians(beta_deg)
    return np.array([math.pi / 2, b, math.pi / 2, -b, *np.radians(tilts_deg), *a_p])


def test_tension_rows_are_the_payloads_balance_in_closed_form():
    """Cables in the x-z plane at +-45 deg: m_P (a_x, 0, g + a_z) = T1 rho1 + T2 rho2 gives
    T1,2 = m_P ((g + a_z) / cos b -+ a_x / sin b) / 2; at a_x = g the first cable goes slack."""
    m, g, t_min = VEHICLE.payload_mass, VEHICLE.gravity, CFG.safety.cable_tension_min_n
    c = s = math.cos(math.radians(45))
    for ax, az in ((0.0, 0.0), (0.0, 2.0), (3.0, 0.0), (g, 0.0)):
        q = ROWS.quantities(_features(a_p=(ax, 0.0, az)))
        t1, t2 = m * ((g + az) / c - ax / s) / 2, m * ((g + az) / c + ax / s) / 2
        assert q[2] + t_min == pytest.approx(t1, abs=1e-9)
        assert q[3] + t_min == pytest.approx(t2, abs=1e-9)
    assert ROWS.quantities(_features(a_p=(g, 0.0, 0.0)))[2] + t_min == pytest.approx(0.0, abs=1e-9)


def test_tilt_separation_and_height_rows_in_closed_form():
    """Tilt: cos(phi) cos(theta) - cos(35 deg); the quads L sqrt(2 - 2 cos(2 b)) apart and
    L cos(b) above the payload; cables folded together (b = 0): no clearance at all."""
    lim, length = CFG.safety, VEHICLE.cable_length
    q = ROWS.quantities(_features(beta_deg=30.0, tilts_deg=(20.0, 10.0, 0.0, 40.0)))
    cos = lambda deg: math.cos(math.radians(deg))  # noqa: E731
    assert q[4] == pytest.approx(cos(20) * cos(10) - cos(lim.tilt_max_deg))
    assert q[5] == pytest.approx(cos(40) - cos(lim.tilt_max_deg)) and q[5] < 0  # past 35 deg
    assert q[0] == pytest.approx(length * math.sqrt(2 - 2 * cos(60)) - lim.quad_separation_min_m)
    assert q[6] == q[7] == pytest.approx(length * cos(30) - lim.payload_below_min_m)
    folded = ROWS.quantities(_features(beta_deg=0.0))
    assert folded[0] == pytest.approx(-lim.quad_separation_min_m, abs=1e-6)
    assert folded[1] == pytest.approx(-lim.cable_clearance_min_m, abs=1e-6)


def test_rows_are_the_first_order_expansion_of_the_margins():
    rng = np.random.default_rng(3)
    x_lin = X_TRIM + rng.normal(0, 0.05, (N, 26))
    u_lin = U_TRIM + rng.normal(0, 5.0, (N, 8))
    cx, cu, lower = ROWS.rows(x_lin, u_lin)
    dx, du = rng.normal(0, 1e-3, (N, 26)), rng.normal(0, 0.1, (N, 8))
    exact = ROWS.margins(x_lin + dx, u_lin + du)
    rows = np.einsum("tkn,tn->tk", cx, x_lin + dx - X_TRIM)
    rows += np.einsum("tkm,tm->tk", cu, u_lin + du - U_TRIM)
    np.testing.assert_allclose(rows - lower, exact, atol=1e-5)


def test_separation_matches_the_measured_safety_set():
    """A state with the cables closer together: the separation row's margin against
    ground.safety on the quads' positions from the model's geometry."""
    x = X_TRIM.copy()
    x[X_INDEX["beta1"]], x[X_INDEX["beta2"]] = math.radians(20), math.radians(-15)
    payload = x[[0, 2, 4]]
    a, b = x[[X_INDEX["alpha1"], X_INDEX["alpha2"]]], x[[X_INDEX["beta1"], X_INDEX["beta2"]]]
    rho = np.stack([-np.sin(b), -np.cos(a) * np.cos(b), np.sin(a) * np.cos(b)], axis=1)
    quads = payload + VEHICLE.cable_length * rho  # flight.model's geometry
    state = dataclasses.make_dataclass("S", ["quad_pos", "quad_q", "payload_pos", "cable_tension"])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], 2)
    measured = safety_metrics(
        state(quads[None], quat.reshape(1, 2, 4), payload[None], np.ones((1, 2)))
    )
    g = ROWS.margins(x, U_TRIM)
    assert g[0] + CFG.safety.quad_separation_min_m == pytest.approx(
        measured["min_quad_separation_m"]
    )
    assert g[1] + CFG.safety.cable_clearance_min_m == pytest.approx(
        measured["min_cable_clearance_m"]
    )


def test_qp_started_outside_the_set_stays_feasible_and_both_solvers_agree():
    """Cables 25 deg apart (quads 0.43 m apart, below the 0.8 m row): soft rows, so a plan
    exists; it leaves the violation as fast as the rotors allow, and piqp agrees."""
    x = X_TRIM.copy()
    x[X_INDEX["beta1"]], x[X_INDEX["beta2"]] = math.radians(12.5), math.radians(-12.5)
    assert ROWS.margins(x, U_TRIM)[0] < -0.3
    ref = np.tile(X_TRIM, (N + 1, 1))
    results = {}
    for solver in ("daqp", "piqp"):
        mpc = MpcController(
            DM, dataclasses.replace(CFG, solver=solver), VEHICLE.rotor_speed_min,
            VEHICLE.rotor_speed_max, ROWS,
        )  # fmt: skip
        results[solver] = r = mpc.solve(x, ref, U_TRIM)
        assert r.status == "solved" and not r.solver_fallback
        assert r.max_slack > 0.1  # the plan starts outside: the slack carries it
        sep = ROWS.margins(r.predicted_states[1:], np.tile(r.u, (N, 1)))[:, 0]
        assert sep[-1] > sep[0]  # and it moves towards the set
    np.testing.assert_allclose(results["daqp"].u, results["piqp"].u, atol=1e-2)


def _gust_flight(preset: str | None, duration_s: float = 8.0):
    """The blended spiral with 0.2 N gusts (seed 1) on the simulator's plant, the fc's
    cascade (5 Hz MPC, inner loop at the actuator rate) in process. (divergence, states,
    max |alpha - 90| deg on the truth)."""
    cfg = load_controller_config(preset=preset)
    sim = load_sim_config()
    sim = dataclasses.replace(
        sim,
        disturbances=dataclasses.replace(sim.disturbances, gust_force_std_n=0.2, gust_seed=1),
    )
    plant = Plant(VEHICLE, sim)
    law = build_laws(DM, laws_config(cfg, TIMING), VEHICLE)["mpc"]  # as tandem-fc
    inner = build_inner_loop(DM, cfg, TIMING, VEHICLE)
    steps = inner.steps if inner else 1
    h = TIMING.control_period_s / steps
    reference = Blended(Spiral(duration_s=30.0), (0.0, 0.0, 0.0)).sample
    u_prev, states = plant.trim_rotor_speeds.copy(), []

    def measured():
        s = plant.published_state()
        return paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates,
                           s.payload_pos, s.payload_vel)  # fmt: skip

    for k in range(round(duration_s / TIMING.control_period_s)):
        x = measured()
        x_plan = inner.plan_state(x) if inner else None  # the tube nominal, as the fc
        u0 = law.control(x, reference, k * TIMING.control_period_s, u_prev, x_plan).u
        if inner:
            u0 = inner.start_tick(x_plan, u0, law.disturbance(), x=x)
        for j in range(steps):
            plant.set_rotor_speeds(inner.command(measured(), j) if inner and j else u0)
            divergence = plant.advance(h)
            if divergence is not None:
                return divergence.reason, states, None
            states.append(plant.state())
        u_prev = inner.applied_mean() if inner else u0
    alpha, _ = cable_angles(np.array([s.quad_pos for s in states]),
                            np.array([s.payload_pos for s in states]))  # fmt: skip
    return None, states, float(np.max(np.abs(np.degrees(alpha) - 90.0)))


def test_gust_flight_tilts_the_cables_past_the_bands_and_keeps_the_safety_set():
    divergence, states, alpha_excursion = _gust_flight(None)
    assert divergence is None
    band = CFG.bounds.alpha_max_deg - 90.0 + CFG.cable_band_widening_deg
    assert alpha_excursion > band  # where the held preset's QP band would have bound
    bodies = ("quad_pos", "quad_q", "payload_pos", "cable_tension")
    safety = safety_metrics(
        types.SimpleNamespace(**{f: np.array([getattr(s, f) for s in states]) for f in bodies})
    )
    # the flight is short: safety judged only
    summary = FlightSummary("mpc", "spiral", Result.COMPLETED, safety=Safety(**safety))
    assert verdict(summary, load_limits()) is None, safety
