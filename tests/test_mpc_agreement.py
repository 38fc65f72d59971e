"""DAQP (condensed, the default) and piqp (sparse) give the same MPC answers as the exact
one, on the paper's model: on QPs recorded from the 30 s step-start spiral and along a
closed loop.

The exact answer is piqp at tolerances 1e-11 (``tight``). tests/data/mpc_qps.npz holds
(x, x_ref, u_prev) of the step transient's 25 ticks and every 5th tick after, written by
``python bench/mpc_solve.py --record tests/data/mpc_qps.npz``. Measured (2026-12-15): DAQP vs
tight 8e-7 rad/s first move, 1e-5 rad/s plan; piqp as configured vs tight 7.6e-5 / 7.2e-4
rad/s. What these bounds reject: piqp's old tolerances 1e-6 (1.4e-2 rad/s first move) and
DAQP at primal_tol 1e-6 (2.6e-3 rad/s: soft rows violated by 1e-6 pay no penalty).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.mpc import MpcController
from flight.offline import fly
from ground.trajectories import Spiral

RECORDED = Path(__file__).parent / "data" / "mpc_qps.npz"
TIGHT_EPS = 1e-11


@pytest.fixture(scope="module")
def setup():
    vehicle = load_vehicle()
    cfg = load_controller_config()
    dt_s = load_timing().control_period_s
    return vehicle, cfg, discrete_model(vehicle, dt_s), dt_s


def variant(cfg, name):
    """The default controller, or ("paper_weights") the same with the paper's Q/Qf and bands:
    more aggressive, so the soft rows bind on the recorded ticks whatever the default is
    tuned to."""
    if name == "default":
        return cfg
    paper = load_controller_config(preset="paper")
    return dataclasses.replace(
        cfg,
        q_diag=paper.q_diag,
        qf_diag=paper.qf_diag,
        cable_band_widening_deg=paper.cable_band_widening_deg,
    )


def make(setup, solver, tight=False, name="default"):
    vehicle, cfg, dm, _ = setup
    cfg = dataclasses.replace(variant(cfg, name), solver=solver)
    if tight:
        piqp = dataclasses.replace(
            cfg.piqp,
            eps_abs=TIGHT_EPS,
            eps_rel=TIGHT_EPS / 10,
            eps_duality_gap_abs=TIGHT_EPS,
            eps_duality_gap_rel=TIGHT_EPS / 10,
            max_iter=500,
        )
        cfg = dataclasses.replace(cfg, piqp=piqp)
    return MpcController(dm, cfg, vehicle.rotor_speed_min, vehicle.rotor_speed_max)


def test_default_solver_is_daqp(setup):
    _, cfg, _, _ = setup
    assert cfg.solver == "daqp"


@pytest.mark.parametrize("name", ["default", "paper_weights"])
def test_recorded_qps_agree_with_the_exact_answer(setup, name):
    qps = np.load(RECORDED)
    assert len(qps["x"]) >= 40 and qps["x_ref"].shape[1:] == (11, 26)
    daqp, piqp = make(setup, "daqp", name=name), make(setup, "piqp", name=name)
    tight = make(setup, "piqp", True, name=name)
    worst = dict.fromkeys(
        ("daqp_first", "daqp_plan", "daqp_states", "piqp_first", "piqp_plan"), 0.0
    )
    n_soft_violated = 0
    for x, x_ref, u_prev in zip(qps["x"], qps["x_ref"], qps["u_prev"], strict=True):
        a = daqp.solve(x, x_ref, u_prev)  # hot-started from the previous recorded QP
        b = piqp.solve(x, x_ref, u_prev)
        t = tight.solve(x, x_ref, u_prev)
        assert a.status == b.status == t.status == "solved"
        assert a.solver == "daqp" and not a.solver_fallback
        worst["daqp_first"] = max(worst["daqp_first"], np.abs(a.u - t.u).max())
        worst["daqp_plan"] = max(worst["daqp_plan"], np.abs(daqp._plan_du - tight._plan_du).max())
        worst["daqp_states"] = max(
            worst["daqp_states"], np.abs(a.predicted_states - t.predicted_states).max()
        )
        worst["piqp_first"] = max(worst["piqp_first"], np.abs(b.u - t.u).max())
        worst["piqp_plan"] = max(worst["piqp_plan"], np.abs(piqp._plan_du - tight._plan_du).max())
        assert a.cost == pytest.approx(t.cost, rel=1e-6)
        assert a.max_slack == pytest.approx(t.max_slack, abs=1e-6)
        n_soft_violated += t.max_slack > 1e-4
    if name == "paper_weights":  # the soft rows (DAQP's own slack penalty) are exercised
        assert n_soft_violated >= 5
    assert worst["daqp_first"] <= 2e-5, worst  # rad/s
    assert worst["daqp_plan"] <= 1e-4, worst  # rad/s, all N moves
    assert worst["daqp_states"] <= 2e-6, worst  # SI state units
    assert worst["piqp_first"] <= 1e-3, worst
    assert worst["piqp_plan"] <= 1e-2, worst


def test_closed_loop_daqp_matches_exact_every_tick_and_piqp_flies_the_same(setup):
    """6 s of the step-start spiral flown by DAQP: every tick's first move and plan agree
    with the exact answer to the same QP; the loop flown by piqp stays within 2 mm of it."""
    vehicle, cfg, dm, dt_s = setup
    tight = make(setup, "piqp", True)
    gaps = []

    class Shadowed(MpcController):
        def solve(self, x, x_ref, u_prev, **kw):
            res = super().solve(x, x_ref, u_prev, **kw)
            exact = tight.solve(x, x_ref, u_prev)
            assert res.solver == "daqp" and exact.status == "solved"
            gaps.append(
                (
                    np.abs(res.u - exact.u).max(),
                    np.abs(self._plan_du - tight._plan_du).max(),
                    np.abs(res.predicted_states - exact.predicted_states).max(),
                )
            )
            return res

    x0 = dm.trim.x.copy()
    x0[:6] = 0.0  # payload at rest at the origin: a 1 m step to the spiral's start
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1, duration_s=6.0)
    daqp_cfg = dataclasses.replace(cfg, solver="daqp")
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    args = (x0, traj.sample, 6.0, dt_s, dm.trim.x, dm.trim.u)
    flown = fly(PaperModel(vehicle), Shadowed(dm, daqp_cfg, lo, hi), *args)
    assert flown.diverged_at_s is None and len(gaps) == 30
    first, plan, states = np.array(gaps).max(axis=0)
    assert first <= 2e-5 and plan <= 1e-4 and states <= 2e-6, (first, plan, states)
    by_piqp = fly(PaperModel(vehicle), make(setup, "piqp"), *args)
    assert by_piqp.diverged_at_s is None
    assert np.abs(flown.payload_position - by_piqp.payload_position).max() <= 2e-3  # m
