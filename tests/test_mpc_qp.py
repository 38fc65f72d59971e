"""The MPC's QP, both formulations (sparse by piqp, condensed by DAQP), against
independent solutions on small hand-made LTI systems, and the controller's contract.

Unconstrained: the condensed least-squares closed form. Constrained: each solver's answer
is certified optimal by an active-set KKT solve in scipy on an independently written dense
(condensed) formulation: same primal point, multipliers of the right sign, every
constraint satisfied.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla

from flight.config import load_controller_config
from flight.fc_messages import qp_status_id
from flight.mpc import TrackingQp
from flight.qp_condensed import CondensedQp
from flight.qp_problem import TrackingProblem
from messages.dialect import mavlink

SOLVERS = ("piqp", "daqp")
DAQP_SETTINGS = load_controller_config().daqp
SETTINGS = dataclasses.replace(
    load_controller_config().piqp,
    eps_abs=1e-9,
    eps_rel=1e-10,
    eps_duality_gap_abs=1e-9,
    eps_duality_gap_rel=1e-10,
)


def system(seed=0, n=4, m=2):
    """A random, marginally unstable discrete LTI system (A (n,n), B (n,m))."""
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = 0.5 * rng.standard_normal((n, m))
    return A, B


def condensed(A, B, N):
    """X = Phi dx0 + Gamma U with X = (dx_0..dx_N), U = (du_0..du_{N-1})."""
    n, m = B.shape
    Phi = np.vstack([np.linalg.matrix_power(A, t) for t in range(N + 1)])
    Gam = np.zeros(((N + 1) * n, N * m))
    for t in range(1, N + 1):
        for j in range(t):
            Gam[t * n : (t + 1) * n, j * m : (j + 1) * m] = np.linalg.matrix_power(A, t - 1 - j) @ B
    return Phi, Gam


def make_qp(
    A, B, N, q, qf, r, soft=((), (), ()), box=1e6, step=None, l1=10.0, quad=100.0,
    solver="piqp", **kw,
):  # fmt: skip
    n, m = B.shape
    if solver == "daqp":
        qp_class, settings = CondensedQp, dataclasses.replace(DAQP_SETTINGS, **kw)
    else:
        qp_class, settings = TrackingQp, dataclasses.replace(SETTINGS, **kw)
    problem = TrackingProblem(
        A=A,
        B=B,
        q=np.diag(q),
        qf=np.diag(qf),
        r=np.diag(r),
        horizon=N,
        soft_index=np.array(soft[0], int),
        soft_lower=np.array(soft[1], float),
        soft_upper=np.array(soft[2], float),
        du_min=-box * np.ones(m),
        du_max=box * np.ones(m),
        du_step_max=step,
        slack_l1=l1,
        slack_quadratic=quad,
    )
    return qp_class(problem, settings)


SOLVED = {"piqp": "PIQP_SOLVED", "daqp": "DAQP_OPTIMAL"}


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_matches_condensed_least_squares(solver):
    A, B = system()
    n, m, N = 4, 2, 6
    q, qf, r = np.array([3.0, 1, 2, 0.5]), np.array([10.0, 5, 1, 1]), np.array([0.2, 0.7])
    qp = make_qp(A, B, N, q, qf, r, solver=solver)
    rng = np.random.default_rng(1)
    dx0, dref = rng.standard_normal(n), rng.standard_normal((N + 1, n))
    sol = qp.solve(dx0, dref, np.zeros(m))
    assert sol.status == SOLVED[solver] and sol.solved

    Phi, Gam = condensed(A, B, N)
    Qb = np.diag(np.concatenate([np.tile(q, N), qf]))
    Rb = np.diag(np.tile(r, N))
    U = np.linalg.solve(Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ (dref.ravel() - Phi @ dx0))
    X = Phi @ dx0 + Gam @ U
    np.testing.assert_allclose(sol.du.ravel(), U, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sol.dx.ravel(), X, rtol=1e-6, atol=1e-7)
    e = X - dref.ravel()
    assert sol.cost == pytest.approx(e @ Qb @ e + U @ Rb @ U, rel=1e-7)
    if solver == "piqp":
        assert qp.size == {"variables": (N + 1) * n + N * m, "equalities": (N + 1) * n,
                           "inequalities": N * m}  # fmt: skip
    else:
        assert qp.size == {"variables": N * m, "equalities": 0, "inequalities": N * m, "soft": 0}


@pytest.mark.parametrize("solver", SOLVERS)
def test_disturbance_and_input_target_match_the_closed_form(solver):
    """x_{t+1} = A x_t + B u_t + d and R on (u - g): the condensed least squares with the
    disturbance's free response Psi d and the target in the normal equations."""
    A, B = system(seed=2)
    n, m, N = 4, 2, 6
    q, qf, r = np.array([2.0, 1, 3, 0.5]), np.array([8.0, 2, 4, 1]), np.array([0.3, 0.6])
    qp = make_qp(A, B, N, q, qf, r, solver=solver)
    rng = np.random.default_rng(4)
    dx0, dref = rng.standard_normal(n), rng.standard_normal((N + 1, n))
    d, g = 0.3 * rng.standard_normal(n), rng.standard_normal(m)
    sol = qp.solve(dx0, dref, np.zeros(m), d, g)
    assert sol.status == SOLVED[solver]

    Phi, Gam = condensed(A, B, N)
    Psi = np.vstack([sum((np.linalg.matrix_power(A, j) for j in range(t)), np.zeros((n, n)))
                     for t in range(N + 1)])  # fmt: skip
    Qb = np.diag(np.concatenate([np.tile(q, N), qf]))
    Rb = np.diag(np.tile(r, N))
    free = Phi @ dx0 + Psi @ d
    U = np.linalg.solve(
        Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ (dref.ravel() - free) + Rb @ np.tile(g, N)
    )
    X = free + Gam @ U
    np.testing.assert_allclose(sol.du.ravel(), U, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sol.dx.ravel(), X, rtol=1e-6, atol=1e-7)
    e, eu = X - dref.ravel(), U - np.tile(g, N)
    assert sol.cost == pytest.approx(e @ Qb @ e + eu @ Rb @ eu, rel=1e-7)
    # the plan moved: d and g are not ignored
    U0 = np.linalg.solve(Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ (dref.ravel() - Phi @ dx0))
    assert np.abs(U - U0).max() > 0.1
    # None again: back to the plain problem (no disturbance or target left behind)
    plain = qp.solve(dx0, dref, np.zeros(m))
    np.testing.assert_allclose(plain.du.ravel(), U0, rtol=1e-6, atol=1e-7)


def dense_problem(A, B, N, q, qf, r, soft, box, step, l1, quad, dx0, dref, du_prev):
    """The same QP written independently in w = (U, S): 1/2 w'Hw + f'w, Gw <= h."""
    n, m = B.shape
    idx, lo, hi = (np.asarray(v) for v in soft)
    ns = len(idx)
    Phi, Gam = condensed(A, B, N)
    Qb = np.diag(np.concatenate([np.tile(q, N), qf]))
    nu, nsl = N * m, N * ns
    H = np.zeros((nu + nsl, nu + nsl))
    H[:nu, :nu] = 2 * (Gam.T @ Qb @ Gam + np.diag(np.tile(r, N)))
    H[nu:, nu:] = 2 * quad * np.eye(nsl)
    f = np.concatenate([2 * Gam.T @ Qb @ (Phi @ dx0 - dref.ravel()), l1 * np.ones(nsl)])
    rows, rhs = [], []

    def add(g, h):
        rows.append(g)
        rhs.append(h)

    for j in range(nu):
        e = np.zeros(nu + nsl)
        e[j] = 1
        add(e, box)
        add(-e, box)
    for t in range(N):
        for i in range(m):
            e = np.zeros(nu + nsl)
            e[t * m + i] = 1
            prev = du_prev[i]
            if t > 0:
                e[(t - 1) * m + i] = -1
                prev = 0.0
            add(e, step + prev)
            add(-e, step - prev)
    for t in range(1, N + 1):
        for k in range(ns):
            gx = np.concatenate([Gam[t * n + idx[k]], np.zeros(nsl)])
            free = (Phi @ dx0)[t * n + idx[k]]
            es = np.zeros(nu + nsl)
            es[nu + (t - 1) * ns + k] = 1
            add(-gx - es, -(lo[k] - free))
            add(gx - es, hi[k] - free)
            add(-es, 0.0)
    return H, f, np.array(rows), np.array(rhs), Phi, Gam


@pytest.mark.parametrize("solver", SOLVERS)
def test_constrained_solution_is_certified_by_active_set_kkt(solver):
    A, B = system(seed=3)
    n, N = 4, 5
    q, qf, r = np.array([5.0, 1, 5, 1]), np.array([20.0, 2, 20, 2]), np.array([0.05, 0.05])
    soft = ((0, 2), (-0.3, -0.2), (0.3, 0.25))
    box, step, l1, quad = 1.0, 0.4, 2.0, 50.0
    qp = make_qp(A, B, N, q, qf, r, soft=soft, box=box, step=step, l1=l1, quad=quad, solver=solver)
    dx0 = np.array([0.5, -0.8, -0.4, 0.6])
    dref = np.tile([1.0, 0.0, -1.0, 0.0], (N + 1, 1))
    du_prev = np.array([0.9, -0.9])
    sol = qp.solve(dx0, dref, du_prev)
    assert sol.solved and sol.status in (SOLVED[solver], "DAQP_SOFT_OPTIMAL")

    H, f, G, h, Phi, Gam = dense_problem(
        A, B, N, q, qf, r, soft, box, step, l1, quad, dx0, dref, du_prev
    )
    w = np.concatenate([sol.du.ravel(), sol.slack.ravel()])
    resid = G @ w - h
    assert resid.max() < 1e-6  # feasible
    active = resid > -1e-6
    n_act = int(active.sum())
    assert 2 <= n_act < len(h)  # the test really exercises constraints, not all of them
    Ga = G[active]
    K = np.block([[H, Ga.T], [Ga, np.zeros((n_act, n_act))]])
    kkt = sla.lstsq(K, np.concatenate([-f, h[active]]))[0]
    w_kkt, lam = kkt[: len(w)], kkt[len(w) :]
    np.testing.assert_allclose(w, w_kkt, atol=1e-6)
    assert lam.min() > -1e-6  # dual feasible: a true optimum, not just a feasible point
    assert (G @ w_kkt - h).max() < 1e-6
    # slacks are the exact violations of the soft bounds (L1 + quadratic penalty)
    X = (Phi @ dx0 + Gam @ sol.du.ravel()).reshape(N + 1, n)
    np.testing.assert_allclose(sol.dx, X, atol=1e-7)
    idx, lo, hi = (np.asarray(v) for v in soft)
    viol = np.maximum(np.maximum(lo - X[1:, idx], X[1:, idx] - hi), 0)
    assert viol.max() > 1e-3
    np.testing.assert_allclose(sol.slack, viol, atol=1e-6)
    e = X - dref
    cost = np.sum(e[:-1] ** 2 * q) + e[-1] ** 2 @ qf + np.sum(sol.du**2 * r)
    cost += l1 * viol.sum() + quad * np.sum(viol**2)
    assert sol.cost == pytest.approx(cost, rel=1e-6)


def test_updates_match_fresh_solvers_and_all_backends_agree():
    """piqp reused vs fresh vs its other KKT backend, and DAQP hot-started from the last
    solve vs a fresh DAQP: the same answers."""
    A, B = system(seed=5)
    n, m, N = 4, 2, 8
    q, qf, r = np.ones(n), 3 * np.ones(n), np.array([0.1, 0.1])
    kwargs = dict(soft=((1,), (-0.2,), (0.2,)), box=0.8, step=0.3)
    reused = make_qp(A, B, N, q, qf, r, **kwargs)
    hot = make_qp(A, B, N, q, qf, r, solver="daqp", **kwargs)
    rng = np.random.default_rng(7)
    for _ in range(4):
        dx0, dref = rng.standard_normal(n), rng.standard_normal((N + 1, n))
        du_prev = rng.uniform(-0.8, 0.8, m)
        a = reused.solve(dx0, dref, du_prev)
        b = make_qp(A, B, N, q, qf, r, **kwargs).solve(dx0, dref, du_prev)
        c = make_qp(A, B, N, q, qf, r, kkt_solver="sparse_ldlt", **kwargs).solve(dx0, dref, du_prev)
        d = hot.solve(dx0, dref, du_prev)
        e = make_qp(A, B, N, q, qf, r, solver="daqp", **kwargs).solve(dx0, dref, du_prev)
        assert a.status == b.status == c.status == "PIQP_SOLVED"
        assert d.solved and e.solved
        np.testing.assert_allclose(a.du, b.du, atol=1e-6)
        np.testing.assert_allclose(a.du, c.du, atol=1e-6)
        np.testing.assert_allclose(d.du, a.du, atol=1e-6)
        np.testing.assert_allclose(d.du, e.du, atol=1e-9)
        assert d.cost == pytest.approx(a.cost, rel=1e-7)
        assert np.abs(a.du[0] - du_prev).max() <= 0.3 + 1e-6
        assert np.abs(np.diff(a.du, axis=0)).max() <= 0.3 + 1e-6
        assert np.abs(a.du).max() <= 0.8 + 1e-6


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_hard_bounds_are_reported(solver):
    A, B = system()
    qp = make_qp(A, B, 4, np.ones(4), np.ones(4), np.ones(2), box=1.0, step=0.1, solver=solver)
    sol = qp.solve(np.zeros(4), np.zeros((5, 4)), np.array([3.0, 0.0]))  # 2 steps out of the box
    assert not sol.solved and sol.status != SOLVED[solver]


# --- MpcController on the paper's discrete model: result contract and fallbacks ---


@pytest.fixture(scope="module")
def paper():
    from common.timing import load_timing
    from common.vehicle import load_vehicle
    from flight.linearize import discrete_model

    vehicle = load_vehicle()
    # the default MPC (envelope, solvers) with the paper's weights and bands: the step tick
    # then binds rate limits and soft bounds, whatever the default weights are tuned to
    paper = load_controller_config(preset="paper")
    cfg = dataclasses.replace(
        load_controller_config(),
        q_diag=paper.q_diag,
        qf_diag=paper.qf_diag,
        cable_band_widening_deg=paper.cable_band_widening_deg,
    )
    return vehicle, cfg, discrete_model(vehicle, load_timing().control_period_s)


def controller(paper, cfg=None, u_min=None, u_max=None, solver=None):
    from flight.mpc import MpcController

    vehicle, base, dm = paper
    cfg = cfg or base
    if solver is not None:
        cfg = dataclasses.replace(cfg, solver=solver)
    lo = vehicle.rotor_speed_min if u_min is None else u_min
    hi = vehicle.rotor_speed_max if u_max is None else u_max
    return MpcController(dm, cfg, lo, hi)


def starved(cfg):
    """``cfg`` with both solvers allowed a single iteration: the step tick fails."""
    return dataclasses.replace(
        cfg,
        piqp=dataclasses.replace(cfg.piqp, max_iter=1),
        daqp=dataclasses.replace(cfg.daqp, iter_limit=1),
    )


def step_reference(dm, N):
    ref = np.tile(dm.trim.x, (N + 1, 1))
    ref[:, 0] = 1.0  # the paper's 1 m step in x
    return ref


def n_soft_active(mpc, res, tol=1e-6):
    """How many soft bounds the plan of ``res`` meets or violates (stage, bound) pairs."""
    v = res.predicted_states[1:, mpc._soft_index] - mpc._x_trim[mpc._soft_index]
    return int(np.sum(np.maximum(mpc._soft_lower - v, v - mpc._soft_upper) > -tol))


def within_step(u, u_prev, step):
    return np.abs(np.asarray(u) - u_prev).max() <= step + 1e-9


@pytest.mark.parametrize("solver", SOLVERS)
def test_solved_tick_obeys_the_contract(paper, solver):
    _, cfg, dm = paper
    mpc = controller(paper, solver=solver)
    N = mpc.horizon
    res = mpc.solve(dm.trim.x, step_reference(dm, N), dm.trim.u)
    assert res.status == "solved" and not res.fallback and res.qp_status == SOLVED[solver]
    assert res.solver == solver and not res.solver_fallback
    assert res.u.shape == (8,) and res.predicted_states.shape == (N + 1, 26)
    np.testing.assert_allclose(res.predicted_states[0], dm.trim.x, atol=1e-9)
    assert within_step(res.u, dm.trim.u, cfg.envelope.rotor_step_max_rad_s)
    assert np.abs(res.u - dm.trim.u).max() > 50  # the step is worth moving for
    assert res.iterations > 0 and res.solve_time_s > 0 and res.cost > 0
    # the prediction is the linear model driven by the plan's inputs
    x1 = dm.trim.x + dm.B @ (res.u - dm.trim.u)  # from trim, dx_0 = 0
    np.testing.assert_allclose(res.predicted_states[1], x1, atol=1e-6)
    sizes = mpc.qp_size
    if solver == "piqp":
        assert sizes["variables"] == 26 * (N + 1) + 8 * N + 11 * N
        assert sizes["equalities"] == 26 * (N + 1)
    else:  # inputs only; rows: rate limits (8 N) and soft bounds (11 N); the box is simple
        assert sizes == {"variables": 8 * N, "equalities": 0, "inequalities": 8 * N + 8 * N
                         + 11 * N, "soft": 11 * N}  # fmt: skip


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_hard_bound_yields_flagged_trim_fallback(paper, solver):
    _, cfg, dm = paper
    # rotor box [600, 700] but the last applied speed 449 allows only [349, 549]: infeasible
    mpc = controller(paper, u_min=600.0, u_max=700.0, solver=solver)
    res = mpc.solve(dm.trim.x, step_reference(dm, mpc.horizon), dm.trim.u)
    assert res.fallback and res.status == "fallback_trim" and res.solver == ""
    piqp_failures = ("PIQP_PRIMAL_INFEASIBLE", "PIQP_MAX_ITER_REACHED", "PIQP_NUMERICS")
    if solver == "piqp":
        assert res.qp_status in piqp_failures
    else:  # DAQP says so, piqp is asked too and agrees
        first, second = res.qp_status.split(">")
        assert first == "DAQP_INFEASIBLE" and second in piqp_failures
    assert np.all(np.isfinite(res.u)) and np.all(np.isfinite(res.predicted_states))
    assert np.all(res.u >= 600.0) and np.all(res.u <= 700.0)  # rotor limits win
    np.testing.assert_allclose(res.u, 600.0)  # the box point nearest the last speed
    assert np.isfinite(res.cost) and np.isfinite(res.max_slack)


def test_forced_daqp_failure_is_answered_by_piqp_and_flagged(paper):
    """DAQP allowed one iteration cannot solve the step tick: piqp's answer is applied,
    the result says so, and it is piqp's exact answer (not a fallback plan)."""
    _, cfg, dm = paper
    one_iteration = dataclasses.replace(cfg, daqp=dataclasses.replace(cfg.daqp, iter_limit=1))
    mpc = controller(paper, cfg=one_iteration, solver="daqp")
    ref = step_reference(dm, mpc.horizon)
    res = mpc.solve(dm.trim.x, ref, dm.trim.u)
    assert res.status == "solved" and not res.fallback
    assert res.solver == "piqp" and res.solver_fallback
    assert res.qp_status == "DAQP_ITERLIMIT>PIQP_SOLVED"
    assert qp_status_id(res) == mavlink.TANDEM_QP_STATUS_SOLVED_BY_PIQP  # and so says the wire
    alone = controller(paper, solver="piqp").solve(dm.trim.x, ref, dm.trim.u)
    np.testing.assert_array_equal(res.u, alone.u)
    np.testing.assert_array_equal(res.predicted_states, alone.predicted_states)
    # a DAQP allowed to iterate gives the same plan, itself
    own = controller(paper, solver="daqp").solve(dm.trim.x, ref, dm.trim.u)
    assert own.solver == "daqp" and not own.solver_fallback
    assert qp_status_id(own) == qp_status_id(alone) == mavlink.TANDEM_QP_STATUS_SOLVED
    np.testing.assert_allclose(own.u, res.u, atol=1e-3)


@pytest.mark.parametrize("solver", SOLVERS)
def test_failed_solve_after_a_good_one_shifts_the_plan(paper, solver):
    _, cfg, dm = paper
    mpc = controller(paper, solver=solver)
    ref = step_reference(dm, mpc.horizon)
    good = mpc.solve(dm.trim.x, ref, dm.trim.u)
    assert good.status == "solved"
    bad = controller(paper, cfg=starved(cfg), solver=solver)
    first = bad.solve(dm.trim.x, ref, dm.trim.u)
    assert first.fallback and first.status == "fallback_trim"
    expected_status = {"piqp": "PIQP_MAX_ITER_REACHED",
                       "daqp": "DAQP_ITERLIMIT>PIQP_MAX_ITER_REACHED"}  # fmt: skip
    assert first.qp_status == expected_status[solver]
    np.testing.assert_allclose(first.u, dm.trim.u)

    # a controller that solved once, then fails: the plan's second move, bounded
    mpc._piqp._solver.settings.max_iter = 1  # starve the solvers already set up (test only)
    if mpc._daqp is not None:
        mpc._daqp._model.settings = {"iter_limit": 1}
    plan_du = mpc._plan_du.copy()
    nxt = mpc.solve(good.predicted_states[1] + 0.01, ref, good.u)  # not the solved problem
    assert nxt.fallback and nxt.status == "fallback_shifted"
    step = cfg.envelope.rotor_step_max_rad_s
    expected = np.clip(plan_du[1] + dm.trim.u, good.u - step, good.u + step)
    np.testing.assert_allclose(nxt.u, np.clip(expected, 0, 700))
    assert within_step(nxt.u, good.u, step)
    # a new flight (law reset) never falls back to the last flight's plan
    again = controller(paper, solver=solver)
    again.solve(dm.trim.x, ref, dm.trim.u)
    again.forget_trajectory()
    again._piqp._solver.settings.max_iter = 1
    if again._daqp is not None:
        again._daqp._model.settings = {"iter_limit": 1}
    reset_fallback = again.solve(good.predicted_states[1] + 0.01, ref, dm.trim.u)
    assert reset_fallback.status == "fallback_trim"
    u_prev = nxt.u
    for _ in range(mpc.horizon + 1):  # the plan runs out: trim, still rate-limited
        res = mpc.solve(good.predicted_states[1] + 0.01, ref, u_prev)
        assert res.fallback and within_step(res.u, u_prev, step)
        assert np.all(np.isfinite(res.u)) and res.u.min() >= 0 and res.u.max() <= 700
        u_prev = res.u
    assert res.status == "fallback_trim"


@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_state_never_reaches_the_solver(paper, solver):
    _, cfg, dm = paper
    mpc = controller(paper, solver=solver)
    x = dm.trim.x.copy()
    x[3] = np.nan
    res = mpc.solve(x, step_reference(dm, mpc.horizon), dm.trim.u)
    assert res.fallback and res.qp_status == "not_run"
    assert np.all(np.isfinite(res.u)) and np.all(np.isfinite(res.predicted_states))


@pytest.mark.parametrize("solver", SOLVERS)
def test_matched_disturbance_and_shifted_target_shift_the_plan_exactly(paper, solver):
    """A disturbance d = B w acts like an input offset w: with the target, the last input
    and hence the rate bounds shifted by -w, the optimal plan is the plain one minus w and
    the predicted states are the same (soft bounds and rate limits active on the step)."""
    _, cfg, dm = paper
    tight = dataclasses.replace(cfg, piqp=SETTINGS, solver=solver)
    mpc, shifted = controller(paper, cfg=tight), controller(paper, cfg=tight)
    ref = step_reference(dm, mpc.horizon)
    w = np.array([3.0, -2.0, 1.5, 4.0, -1.0, 2.5, -3.5, 0.5])  # rad/s
    plain = mpc.solve(dm.trim.x, ref, dm.trim.u)
    moved = shifted.solve(
        dm.trim.x, ref, dm.trim.u - w, disturbance=dm.B @ w, u_target=dm.trim.u - w
    )
    assert plain.status == moved.status == "solved"
    assert plain.solver == moved.solver == solver
    assert n_soft_active(mpc, plain) >= 5  # soft bounds bind: the test is not unconstrained
    np.testing.assert_allclose(moved.u, plain.u - w, atol=1e-4)
    np.testing.assert_allclose(moved.predicted_states, plain.predicted_states, atol=1e-6)
    assert moved.cost == pytest.approx(plain.cost, rel=1e-6)
    # and without the target the same disturbance gives a different plan
    other = controller(paper, cfg=tight).solve(dm.trim.x, ref, dm.trim.u - w, disturbance=dm.B @ w)
    assert np.abs(other.u - moved.u).max() > 0.05  # R is small: 0.26 rad/s here


@pytest.mark.parametrize("solver", SOLVERS)
def test_offset_free_inputs_are_validated(paper, solver):
    _, _, dm = paper
    mpc = controller(paper, solver=solver)
    ref = step_reference(dm, mpc.horizon)
    with pytest.raises(ValueError, match=r"disturbance must have shape \(26,\)"):
        mpc.solve(dm.trim.x, ref, dm.trim.u, disturbance=np.zeros(3))
    with pytest.raises(ValueError, match=r"u_target must have shape \(8,\)"):
        mpc.solve(dm.trim.x, ref, dm.trim.u, u_target=np.zeros(26))
    d = np.zeros(26)
    d[4] = np.nan
    res = mpc.solve(dm.trim.x, ref, dm.trim.u, disturbance=d)  # NaN: never reaches the solver
    assert res.fallback and res.qp_status == "not_run" and np.all(np.isfinite(res.u))
