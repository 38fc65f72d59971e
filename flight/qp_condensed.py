"""The MPC's tracking QP condensed onto its N*m inputs, solved by DAQP (dual active set).

Same problem as :class:`flight.mpc.TrackingQp` (see there for the objective): the states
are eliminated with the prediction x = Phi dx0 + Psi d + Gamma U, U = (du_0..du_{N-1}), so
DAQP sees only the inputs (scaled, v = U * input_scale):

    min  1/2 v'Hv + f'v + sum_soft (l1 * s + quad * s^2)
    s.t. du_min <= du_t <= du_max                                  (simple bounds, hard)
         |du_0 - du_prev| <= step, |du_t - du_{t-1}| <= step       (hard, optional)
         lo_k - s <= dx_t[i_k] <= hi_k + s, t = 1..N              (DAQP soft rows)
         Cx_t dx_t + Cu_t du_{t-1} + s >= lower_t, t = 1..N        (soft, optional)

The last rows are given per solve (``lin_rows``, the safety set linearized about the last
plan: flight.safety_rows); their matrix changes every tick, so a tick with them also hands
DAQP the constraint matrix (it keeps the working set: hot start).

DAQP's soft rows carry the slack penalty itself: rho = 1 / (2 quad) and w = l1 give
quad * s^2 + l1 * s, the sparse formulation's penalty. H, the constraint matrix and every
map from the tick's data (state, reference, disturbance, target, last input) to f and the
bounds are built once; a tick is a few matrix-vector products and one DAQP solve, which
starts from the working set the last tick ended with (hot start).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import daqp
import numpy as np

from flight.qp_problem import TrackingProblem
from flight.qp_solution import QpSolution

if TYPE_CHECKING:
    from flight.config import DaqpSettings

DAQP_INF = 1e30  # DAQP's "no bound"
DAQP_SOFT = 8  # sense bit of a soft constraint
EXIT_NAMES = {
    2: "DAQP_SOFT_OPTIMAL",
    1: "DAQP_OPTIMAL",
    -1: "DAQP_INFEASIBLE",
    -2: "DAQP_CYCLE",
    -3: "DAQP_UNBOUNDED",
    -4: "DAQP_ITERLIMIT",
    -5: "DAQP_NONCONVEX",
    -6: "DAQP_OVERDETERMINED_INITIAL",
    -7: "DAQP_TIMELIMIT",
    -8: "DAQP_UNSUPPORTED",
}


def prediction_matrices(A: np.ndarray, B: np.ndarray, horizon: int):
    """Stacked predictions over stages 0..N: x = Phi dx0 + Psi d + Gamma U.

    Returns Phi ((N+1)n, n), Psi ((N+1)n, n) (the response to a constant additive d) and
    Gamma ((N+1)n, Nm), block lower triangular with A^(t-1-j) B in block (t, j).
    """
    n, m = B.shape
    N = horizon
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    Phi = np.vstack(powers)
    Psi = np.zeros(((N + 1) * n, n))
    for t in range(1, N + 1):
        Psi[t * n : (t + 1) * n] = Psi[(t - 1) * n : t * n] + powers[t - 1]
    Gamma = np.zeros(((N + 1) * n, N * m))
    for t in range(1, N + 1):
        for j in range(t):
            Gamma[t * n : (t + 1) * n, j * m : (j + 1) * m] = powers[t - 1 - j] @ B
    return Phi, Psi, Gamma


def lin_violation(lin_rows, dx: np.ndarray, du: np.ndarray) -> np.ndarray:
    """(N, k) violations >= 0 of rows (Cx (N, k, n), Cu (N, k, m), lower (N, k)) by stages
    1..N of ``dx`` (N+1, n) with inputs ``du`` (N, m)."""
    cx, cu, lower = lin_rows
    g = np.matmul(cx, dx[1:, :, None])[..., 0] + np.matmul(cu, du[:, :, None])[..., 0]
    return np.maximum(lower - g, 0.0)


class CondensedQp:
    """The tracking QP above for one LTI model (n states, m inputs); DAQP set up once.

    ``problem`` as :class:`flight.qp_problem.TrackingProblem`, with DAQP's ``settings``.
    """

    def __init__(self, problem: TrackingProblem, settings: DaqpSettings) -> None:
        p = problem
        n, m = p.B.shape
        N = p.horizon
        self.n, self.m, self.horizon = n, m, N
        s = self.scale = settings.input_scale
        self.step = p.du_step_max
        ns = self.n_soft = len(p.soft_index)
        self._soft_lower = np.asarray(p.soft_lower, float)
        self._soft_upper = np.asarray(p.soft_upper, float)
        self._slack_l1, self._slack_quadratic = float(p.slack_l1), float(p.slack_quadratic)

        Phi, Psi, Gamma = prediction_matrices(np.asarray(p.A, float), np.asarray(p.B, float), N)
        self._Psi = Psi
        self.n_lin = k_lin = int(p.n_lin_rows)
        self._gamma_stages = Gamma[n:].reshape(N, n, N * m)  # stages 1..N
        self._phi_stages, self._psi_stages = Phi[n:], Psi[n:]  # (N n, n)
        self._lin = (np.zeros((N, k_lin, n)), np.zeros((N, k_lin, m)), np.full((N, k_lin), -np.inf))
        self._w = np.concatenate([np.tile(np.diag(p.q), N), np.diag(p.qf)])  # stages 0..N
        self._r_stack = np.tile(np.diag(p.r), N)  # (N m,)
        W = self._w[:, None]
        GtW = Gamma.T * self._w  # (Nm, (N+1)n)

        # Objective in v = U s: H = 2 (Gamma' W Gamma + R) / s^2,
        # f = (2 Gamma' W (Phi dx0 + Psi d - ref) - 2 R g) / s.
        self._H = 2.0 * (Gamma.T @ (W * Gamma) + np.diag(self._r_stack)) / s**2
        self._f_dx0 = 2.0 * GtW @ Phi / s
        self._f_ref = -2.0 * GtW / s
        self._f_d = 2.0 * GtW @ Psi / s
        self._f_target = -2.0 * self._r_stack / s  # times tile(g, N)

        # Constraints: N m simple bounds on v, then step rows (optional), then soft rows.
        lo_box = np.tile(np.asarray(p.du_min, float) * s, N)
        hi_box = np.tile(np.asarray(p.du_max, float) * s, N)
        rows, lower, upper = [], [lo_box], [hi_box]
        if p.du_step_max is not None:
            D = np.eye(N * m) - np.eye(N * m, k=-m)  # du_t - du_{t-1}; row block 0: du_0
            rows.append(D)
            lower.append(np.full(N * m, -p.du_step_max * s))
            upper.append(np.full(N * m, p.du_step_max * s))
        self._soft_rows = (np.arange(1, N + 1)[:, None] * n + p.soft_index).ravel()  # (N ns,)
        rows.append(Gamma[self._soft_rows] / s)
        # One-sided rows get DAQP's "no bound"; a tick subtracts the free response from
        # it, which leaves +-1e30 unchanged at any sane state (|x| < 1e13).
        soft_lo = np.where(np.isfinite(self._soft_lower), self._soft_lower, -DAQP_INF)
        soft_hi = np.where(np.isfinite(self._soft_upper), self._soft_upper, DAQP_INF)
        self._soft_lo, self._soft_hi = np.tile(soft_lo, N), np.tile(soft_hi, N)
        lower.append(self._soft_lo.copy())
        upper.append(self._soft_hi.copy())
        rows.append(np.zeros((N * k_lin, N * m)))  # the per-solve rows, none until given
        lower.append(np.full(N * k_lin, -DAQP_INF))
        upper.append(np.full(N * k_lin, DAQP_INF))
        self._A = np.ascontiguousarray(np.vstack(rows))
        self._blower = np.ascontiguousarray(np.concatenate(lower))
        self._bupper = np.ascontiguousarray(np.concatenate(upper))
        self._step_row0 = N * m  # first step row (du_0's) in the bound vectors
        self._lin_row0 = len(self._blower) - N * k_lin
        self._soft_row0 = self._lin_row0 - N * ns
        sense = np.zeros(len(self._blower), dtype=np.intc)
        sense[self._soft_row0 :] = DAQP_SOFT
        self._sense = sense
        self._f = np.zeros(N * m)

        # The tick's linear map: [f; free response at the soft rows] = L [dx0; dref], and
        # the same for the disturbance, so a tick is one matrix-vector product.
        self._tick_map = np.vstack(
            [
                np.hstack([self._f_dx0, self._f_ref]),
                np.hstack([Phi[self._soft_rows], np.zeros((N * ns, (N + 1) * n))]),
            ]
        )
        self._d_map = np.vstack([self._f_d, Psi[self._soft_rows]])
        self._tick_in = np.zeros(n + (N + 1) * n)  # [dx0; dref] of the tick
        self._prediction = np.hstack([Phi, Gamma])  # dx = [Phi Gamma] [dx0; U] (+ Psi d)
        self._pred_in = np.zeros(n + N * m)

        n_rows = len(self._blower)
        self.size = {
            "variables": N * m,
            "equalities": 0,
            "inequalities": n_rows,
            "soft": N * ns,
        }
        self._model = daqp.Model()
        self._model.settings = {
            "primal_tol": settings.primal_tol,
            "iter_limit": settings.iter_limit,
        }
        exitflag, _ = self._model.setup(
            self._H, self._f, self._A, self._bupper, self._blower, self._sense
        )
        if exitflag < 0:
            raise ValueError(f"DAQP setup failed: {EXIT_NAMES.get(exitflag, exitflag)}")
        # Per-row weights (the rho_soft/w_soft settings would act on DAQP's normalised rows).
        rho = np.full(n_rows, 1.0 / (2.0 * self._slack_quadratic))
        w = np.full(n_rows, self._slack_l1)
        self._model.soft_weights(rho_l=rho, rho_u=rho, w_l=w, w_u=w)

    def solve(
        self,
        dx0: np.ndarray,
        dref: np.ndarray,
        du_prev: np.ndarray,
        disturbance: np.ndarray | None = None,
        du_target: np.ndarray | None = None,
        lin_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> QpSolution:
        """Solve for state deviation ``dx0`` (n,), reference deviations ``dref`` (N+1, n),
        the previous applied input deviation ``du_prev`` (m,), the model's additive
        disturbance ``disturbance`` (n,), the input deviation target ``du_target`` (m,)
        (None: zero) and the per-solve rows ``lin_rows`` = (Cx (N, k, n), Cu (N, k, m),
        lower (N, k)) of ``n_lin_rows`` k (None: as the last solve's)."""
        N, m, n, s = self.horizon, self.m, self.n, self.scale
        z = self._tick_in
        z[:n] = dx0
        z[n:] = dref.ravel()
        y = self._tick_map @ z
        if disturbance is not None:
            y += self._d_map @ disturbance
        nu = N * m
        if du_target is not None:
            y[:nu] += self._f_target * np.tile(du_target, N)
        self._f[:] = y[:nu]
        r0 = self._soft_row0
        r1 = self._lin_row0
        np.subtract(self._soft_lo, y[nu:], out=self._blower[r0:r1])
        np.subtract(self._soft_hi, y[nu:], out=self._bupper[r0:r1])
        if self.step is not None:
            k = self._step_row0
            np.multiply(du_prev - self.step, s, out=self._blower[k : k + m])
            np.multiply(du_prev + self.step, s, out=self._bupper[k : k + m])
        if lin_rows is not None:
            self._set_lin_rows(dx0, disturbance, *lin_rows)
            self._model.update(A=self._A, f=self._f, bupper=self._bupper, blower=self._blower)
        else:
            self._model.update(f=self._f, bupper=self._bupper, blower=self._blower)
        v, _, exitflag, info = self._model.solve()
        p = self._pred_in
        p[:n] = dx0
        np.multiply(v, 1.0 / s, out=p[n:])
        dx = self._prediction @ p
        if disturbance is not None:
            dx += self._Psi @ disturbance
        du = p[n:].reshape(N, m).copy()
        slack = self._violation(dx, du)
        return QpSolution(
            status=EXIT_NAMES.get(exitflag, f"DAQP_EXIT_{exitflag}"),
            solved=exitflag > 0,
            dx=dx.reshape(N + 1, n),
            du=du,
            slack=slack,
            cost=self._cost(dx, du, dref, du_target, slack),
            iterations=int(info["iterations"]),
        )

    def _set_lin_rows(self, dx0, disturbance, cx, cu, lower) -> None:
        """The per-solve rows in v: (Cx_t Gamma_t + Cu_t E_{t-1}) v / s >= lower_t - Cx_t free_t."""
        N, m, n, k = self.horizon, self.m, self.n, self.n_lin
        rows = np.matmul(cx, self._gamma_stages)  # (N, k, N m)
        for t in range(N):
            rows[t, :, t * m : (t + 1) * m] += cu[t]
        free = self._phi_stages @ dx0
        if disturbance is not None:
            free += self._psi_stages @ disturbance
        r0 = self._lin_row0
        self._A[r0 - N * m :] = rows.reshape(N * k, N * m) / self.scale  # A has no box rows
        self._blower[r0:] = (lower - np.matmul(cx, free.reshape(N, n, 1))[..., 0]).ravel()
        self._lin = (cx, cu, lower)

    def _violation(self, dx: np.ndarray, du: np.ndarray) -> np.ndarray:
        """(N, n_soft + k) soft-bound and per-solve row violations of stages 1..N of ``dx``
        ((N+1) n,) with inputs ``du`` (N, m), >= 0."""
        v = dx[self._soft_rows].reshape(self.horizon, self.n_soft)
        out = np.maximum(np.maximum(self._soft_lower - v, v - self._soft_upper), 0.0)
        if not self.n_lin:
            return out
        return np.hstack([out, lin_violation(self._lin, dx.reshape(self.horizon + 1, -1), du)])

    def _cost(self, dx, du, dref, du_target, slack) -> float:
        """The tracking objective of the plan ``dx`` ((N+1) n,), ``du`` (N, m) with its
        soft-bound violations ``slack``."""
        e = dx - dref.ravel()
        eu = du.ravel() if du_target is None else (du - du_target).ravel()
        return float(
            e @ (self._w * e)
            + eu @ (self._r_stack * eu)
            + self._slack_l1 * slack.sum()
            + self._slack_quadratic * (slack.ravel() @ slack.ravel())
        )
