"""The MPC's QP against independent solutions on small hand-made LTI systems.

Unconstrained: the condensed least-squares closed form. Constrained: the piqp solution is
certified optimal by an active-set KKT solve in scipy on an independently written dense
(condensed) formulation: same primal point, multipliers of the right sign, every
constraint satisfied.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla

from flight.config import load_controller_config
from flight.mpc import TrackingQp

SETTINGS = dataclasses.replace(load_controller_config().solver, eps_abs=1e-9, eps_rel=1e-10)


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


def make_qp(A, B, N, q, qf, r, soft=((), (), ()), box=1e6, step=None, l1=10.0, quad=100.0, **kw):
    n, m = B.shape
    settings = dataclasses.replace(SETTINGS, **kw)
    return TrackingQp(
        A,
        B,
        np.diag(q),
        np.diag(qf),
        np.diag(r),
        N,
        np.array(soft[0], int),
        np.array(soft[1], float),
        np.array(soft[2], float),
        -box * np.ones(m),
        box * np.ones(m),
        step,
        l1,
        quad,
        settings,
    )


def test_unconstrained_matches_condensed_least_squares():
    A, B = system()
    n, m, N = 4, 2, 6
    q, qf, r = np.array([3.0, 1, 2, 0.5]), np.array([10.0, 5, 1, 1]), np.array([0.2, 0.7])
    qp = make_qp(A, B, N, q, qf, r)
    rng = np.random.default_rng(1)
    dx0, dref = rng.standard_normal(n), rng.standard_normal((N + 1, n))
    sol = qp.solve(dx0, dref, np.zeros(m))
    assert sol.status == "PIQP_SOLVED"

    Phi, Gam = condensed(A, B, N)
    Qb = np.diag(np.concatenate([np.tile(q, N), qf]))
    Rb = np.diag(np.tile(r, N))
    U = np.linalg.solve(Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ (dref.ravel() - Phi @ dx0))
    X = Phi @ dx0 + Gam @ U
    np.testing.assert_allclose(sol.du.ravel(), U, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sol.dx.ravel(), X, rtol=1e-6, atol=1e-7)
    e = X - dref.ravel()
    assert sol.cost == pytest.approx(e @ Qb @ e + U @ Rb @ U, rel=1e-7)
    assert qp.size == {"variables": (N + 1) * n + N * m, "equalities": (N + 1) * n,
                       "inequalities": N * m}  # fmt: skip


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


def test_constrained_solution_is_certified_by_active_set_kkt():
    A, B = system(seed=3)
    n, N = 4, 5
    q, qf, r = np.array([5.0, 1, 5, 1]), np.array([20.0, 2, 20, 2]), np.array([0.05, 0.05])
    soft = ((0, 2), (-0.3, -0.2), (0.3, 0.25))
    box, step, l1, quad = 1.0, 0.4, 2.0, 50.0
    qp = make_qp(A, B, N, q, qf, r, soft=soft, box=box, step=step, l1=l1, quad=quad)
    dx0 = np.array([0.5, -0.8, -0.4, 0.6])
    dref = np.tile([1.0, 0.0, -1.0, 0.0], (N + 1, 1))
    du_prev = np.array([0.9, -0.9])
    sol = qp.solve(dx0, dref, du_prev)
    assert sol.status == "PIQP_SOLVED"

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


def test_updates_match_fresh_solvers_and_both_kkt_backends_agree():
    A, B = system(seed=5)
    n, m, N = 4, 2, 8
    q, qf, r = np.ones(n), 3 * np.ones(n), np.array([0.1, 0.1])
    kwargs = dict(soft=((1,), (-0.2,), (0.2,)), box=0.8, step=0.3)
    reused = make_qp(A, B, N, q, qf, r, **kwargs)
    rng = np.random.default_rng(7)
    for _ in range(4):
        dx0, dref = rng.standard_normal(n), rng.standard_normal((N + 1, n))
        du_prev = rng.uniform(-0.8, 0.8, m)
        a = reused.solve(dx0, dref, du_prev)
        b = make_qp(A, B, N, q, qf, r, **kwargs).solve(dx0, dref, du_prev)
        c = make_qp(A, B, N, q, qf, r, kkt_solver="sparse_ldlt", **kwargs).solve(dx0, dref, du_prev)
        assert a.status == b.status == c.status == "PIQP_SOLVED"
        np.testing.assert_allclose(a.du, b.du, atol=1e-6)
        np.testing.assert_allclose(a.du, c.du, atol=1e-6)
        assert np.abs(a.du[0] - du_prev).max() <= 0.3 + 1e-6
        assert np.abs(np.diff(a.du, axis=0)).max() <= 0.3 + 1e-6
        assert np.abs(a.du).max() <= 0.8 + 1e-6


def test_infeasible_hard_bounds_are_reported():
    A, B = system()
    qp = make_qp(A, B, 4, np.ones(4), np.ones(4), np.ones(2), box=1.0, step=0.1)
    sol = qp.solve(np.zeros(4), np.zeros((5, 4)), np.array([3.0, 0.0]))  # 2 steps out of the box
    assert sol.status != "PIQP_SOLVED"
