"""Constrained linear MPC: a sparse multistage QP in deviations about trim, solved by piqp.

:class:`TrackingQp` is the QP for any LTI system (n states, m inputs), built once:

    min  sum_{t<N} (dx_t - r_t)' Q (dx_t - r_t) + (du_t - g)' R (du_t - g)
         + (dx_N - r_N)' Qf (dx_N - r_N) + sum_{t>=1,k} l1 * s_tk + quad * s_tk^2
    s.t. dx_0 = dx(now),  dx_{t+1} = A dx_t + B du_t + d,
         du_min <= du_t <= du_max                      (hard)
         |du_t - du_{t-1}| <= step, du_{-1} = du_prev   (hard, optional)
         lo_k - s_tk <= dx_t[i_k] <= hi_k + s_tk, s_tk >= 0, t = 1..N   (soft)
         Cx_t dx_t + Cu_t du_{t-1} + s_tj >= lower_tj, s_tj >= 0, t = 1..N  (soft, optional)

The last rows are given per solve (the safety set linearized about the last plan:
flight.safety_rows); their values change every tick, their sparsity pattern does not.

``d`` (n,) is a constant additive disturbance of the prediction model and ``g`` (m,) the
input deviation R pulls towards (both zero unless given: offset-free MPC sets them from a
disturbance observer and a target calculation).

Decision variables are ordered by stage, (dx_0, v_0), (dx_t, v_t, s_t), ..., (dx_N, s_N),
with v = du * input_scale, as piqp's ``sparse_multistage`` backend requires. Per solve
only vectors change (``update``); the sparsity pattern is fixed.

:class:`MpcController` maps the paper's 26-state model and the controller config onto it
and adds the safe fallback: a failed or inaccurate solve returns the previous plan shifted
by one tick, or trim once that plan is used up, always finite and within the rotor and
per-tick bounds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import piqp
import scipy.sparse as sp

from flight.config import ControllerConfig, PiqpSettings
from flight.model import X_INDEX
from flight.qp_condensed import CondensedQp, lin_violation
from flight.qp_problem import TrackingProblem
from flight.qp_solution import QpSolution

if TYPE_CHECKING:
    from flight.linearize import DiscreteModel
    from flight.safety_rows import SafetyRows

# Paper state indices used by the bounds.
X_P, ALPHA1, BETA1, ALPHA2, BETA2 = (
    X_INDEX[k] for k in ("x_p", "alpha1", "beta1", "alpha2", "beta2")
)
PSI1, PSI2 = X_INDEX["psi1"], X_INDEX["psi2"]
DPHI1, DTHETA1, DPHI2, DTHETA2 = (
    X_INDEX[k] for k in ("phi1_dot", "theta1_dot", "phi2_dot", "theta2_dot")
)


LIN_ROW_IDLE = 1e9  # lower bound of a per-solve row before its first values (never binds)


class TrackingQp:
    """The sparse tracking QP above for one LTI model (``problem``, as
    :class:`flight.qp_problem.TrackingProblem`); piqp solver set up once."""

    def __init__(self, problem: TrackingProblem, settings: PiqpSettings) -> None:
        p = problem
        n, m = p.B.shape
        N = p.horizon
        self.n, self.m, self.horizon = n, m, N
        self.scale = settings.input_scale
        self.step = p.du_step_max
        self._q, self._qf = np.asarray(p.q, float), np.asarray(p.qf, float)
        self.n_soft = len(p.soft_index)
        self.n_lin = k_lin = int(p.n_lin_rows)
        ns = self.n_soft + k_lin  # slacks per stage: the fixed soft rows', then the given rows'

        # Variable offsets per stage.
        self._x_off = np.zeros(N + 1, int)
        self._v_off = np.zeros(N, int)
        self._s_off = np.zeros(N + 1, int)  # entry 0 unused: no slacks on the fixed dx_0
        k = 0
        for t in range(N + 1):
            self._x_off[t] = k
            k += n
            if t < N:
                self._v_off[t] = k
                k += m
            if t >= 1:
                self._s_off[t] = k
                k += ns
        nz = k
        s = self.scale
        # (stage, entry) -> variable index, for vectorised per-solve updates and extraction
        self._x_idx = self._x_off[:, None] + np.arange(n)
        self._v_idx = self._v_off[:, None] + np.arange(m)
        self._s_idx = self._s_off[1:, None] + np.arange(ns)
        self._w = np.vstack([np.tile(np.diag(self._q), (N, 1)), np.diag(self._qf)])
        self._r_diag = np.diag(np.asarray(p.r, float)).copy()
        self._target_set = self._disturbance_set = False  # c, b hold a target / disturbance

        # Cost: 1/2 z'Pz + c'z, P block diagonal.
        p_diag = np.zeros(nz)
        self._c = np.zeros(nz)
        for t in range(N + 1):
            w = self._qf if t == N else self._q
            p_diag[self._x_off[t] : self._x_off[t] + n] = 2.0 * np.diag(w)
            if t < N:
                p_diag[self._v_off[t] : self._v_off[t] + m] = 2.0 * np.diag(p.r) / s**2
            if t >= 1:
                p_diag[self._s_off[t] : self._s_off[t] + ns] = 2.0 * p.slack_quadratic
                self._c[self._s_off[t] : self._s_off[t] + ns] = p.slack_l1
        P = sp.diags(p_diag, format="csc")

        # Equalities: dx_0 = dx(now); A dx_t + (B/s) v_t - dx_{t+1} = -d (b = 0 until a d is given).
        rows, cols, vals = [], [], []

        def put(r0, c0, block):
            rr, cc = np.nonzero(block)
            rows.extend(rr + r0)
            cols.extend(cc + c0)
            vals.extend(block[rr, cc])

        put(0, self._x_off[0], np.eye(n))
        for t in range(N):
            r0 = n * (t + 1)
            put(r0, self._x_off[t], p.A)
            put(r0, self._v_off[t], p.B / s)
            put(r0, self._x_off[t + 1], -np.eye(n))
        n_eq = n * (N + 1)
        Aeq = sp.csc_matrix((vals, (rows, cols)), shape=(n_eq, nz))
        self._b = np.zeros(n_eq)

        # Inequalities h_l <= G z <= h_u: soft rows, then per-tick change rows.
        rows, cols, vals, lo, hi = [], [], [], [], []
        row = 0
        for t in range(1, N + 1):
            for j in range(self.n_soft):
                xi = self._x_off[t] + p.soft_index[j]
                sj = self._s_off[t] + j
                if np.isfinite(p.soft_lower[j]):  # dx + s >= lo
                    rows += [row, row]
                    cols += [xi, sj]
                    vals += [1.0, 1.0]
                    lo.append(p.soft_lower[j])
                    hi.append(np.inf)
                    row += 1
                if np.isfinite(p.soft_upper[j]):  # dx - s <= hi
                    rows += [row, row]
                    cols += [xi, sj]
                    vals += [1.0, -1.0]
                    lo.append(-np.inf)
                    hi.append(p.soft_upper[j])
                    row += 1
        # the given rows: dense Cx on dx_t, Cu on v_{t-1}, + slack; values set per solve
        self._lin_row0, lin_entries = row, len(vals)
        for t in range(1, N + 1):
            for j in range(k_lin):
                cols_t = [*(self._x_off[t] + np.arange(n)), *(self._v_off[t - 1] + np.arange(m))]
                rows += [row] * (n + m + 1)
                cols += [*cols_t, self._s_off[t] + self.n_soft + j]
                vals += [1.0] * (n + m + 1)  # placeholders: the pattern is what counts
                lo.append(-LIN_ROW_IDLE)  # finite: piqp zeroes rows free on both sides
                hi.append(np.inf)
                row += 1
        self._lin_entries = slice(lin_entries, len(vals))
        self._step_row0 = row
        if p.du_step_max is not None:
            for t in range(N):
                for i in range(m):
                    rows.append(row)
                    cols.append(self._v_off[t] + i)
                    vals.append(1.0)
                    if t >= 1:
                        rows.append(row)
                        cols.append(self._v_off[t - 1] + i)
                        vals.append(-1.0)
                    lo.append(-p.du_step_max * s)
                    hi.append(p.du_step_max * s)
                    row += 1
        self._g_vals = np.array(vals, float)  # coo order
        order = sp.csc_matrix((np.arange(1, len(vals) + 1.0), (rows, cols)), shape=(row, nz))
        self._g_perm = order.data.astype(int) - 1  # csc data entry -> coo entry
        G = order.copy()
        G.data = self._g_vals[self._g_perm]
        self._G = G
        self._h_l, self._h_u = np.array(lo, float), np.array(hi, float)

        # Box: input deviations; slacks >= 0; states free.
        x_l, x_u = np.full(nz, -np.inf), np.full(nz, np.inf)
        for t in range(N):
            x_l[self._v_off[t] : self._v_off[t] + m] = np.asarray(p.du_min) * s
            x_u[self._v_off[t] : self._v_off[t] + m] = np.asarray(p.du_max) * s
        for t in range(1, N + 1):
            x_l[self._s_off[t] : self._s_off[t] + ns] = 0.0

        n_box = int(np.count_nonzero(np.isfinite(x_l) | np.isfinite(x_u)))
        self.size = {"variables": nz, "equalities": n_eq, "inequalities": row + n_box}

        self._solver = piqp.SparseSolver()
        st = self._solver.settings
        st.kkt_solver = getattr(piqp.KKTSolver, settings.kkt_solver)
        st.eps_abs, st.eps_rel, st.max_iter = settings.eps_abs, settings.eps_rel, settings.max_iter
        st.eps_duality_gap_abs = settings.eps_duality_gap_abs
        st.eps_duality_gap_rel = settings.eps_duality_gap_rel
        st.preconditioner_reuse_on_update = True  # P, A, G never change after setup
        self._solver.setup(P, self._c, Aeq, self._b, G, self._h_l, self._h_u, x_l, x_u)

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
        m, s = self.m, self.scale
        wr = self._w * dref
        self._c[self._x_idx] = -2.0 * wr
        const = float(np.sum(wr * dref))
        if du_target is not None:
            self._c[self._v_idx] = np.tile(-2.0 * self._r_diag * du_target / s, (self.horizon, 1))
            const += self.horizon * float(du_target @ (self._r_diag * du_target))
            self._target_set = True
        elif self._target_set:
            self._c[self._v_idx] = 0.0
            self._target_set = False
        self._b[: self.n] = dx0
        if disturbance is not None:
            self._b[self.n :] = np.tile(-disturbance, self.horizon)
            self._disturbance_set = True
        elif self._disturbance_set:
            self._b[self.n :] = 0.0
            self._disturbance_set = False
        if self.step is not None:
            r0 = self._step_row0
            self._h_l[r0 : r0 + m] = (du_prev - self.step) * s
            self._h_u[r0 : r0 + m] = (du_prev + self.step) * s
        if lin_rows is not None:
            self._set_lin_rows(*lin_rows)
            self._solver.update(c=self._c, b=self._b, G=self._G, h_l=self._h_l, h_u=self._h_u)
        else:
            self._solver.update(c=self._c, b=self._b, h_l=self._h_l, h_u=self._h_u)
        status = self._solver.solve()
        res = self._solver.result
        z = res.x
        dx, du, slack = z[self._x_idx], z[self._v_idx] / s, z[self._s_idx]
        return QpSolution(
            status=status.name,
            solved=status.name == "PIQP_SOLVED",
            dx=dx,
            du=du,
            slack=slack,
            cost=float(res.info.primal_obj) + const,
            iterations=int(res.info.iter),
        )

    def _set_lin_rows(self, cx, cu, lower) -> None:
        """The given rows' values (stage by stage, row by row: Cx, Cu / s, slack 1) and bounds."""
        N, k = self.horizon, self.n_lin
        block = np.concatenate([cx, cu / self.scale, np.ones((N, k, 1))], axis=2)
        self._g_vals[self._lin_entries] = block.ravel()
        self._G.data[:] = self._g_vals[self._g_perm]
        r0 = self._lin_row0
        self._h_l[r0 : r0 + N * k] = np.asarray(lower, float).ravel()


@dataclass(frozen=True)
class ControlResult:
    """One MPC tick. ``u`` is always finite and within the rotor and per-tick bounds."""

    u: np.ndarray  # (8,) first move, absolute rotor speeds, rad/s
    predicted_states: np.ndarray  # (N+1, 26) absolute predicted states
    status: str  # "solved", "fallback_shifted" or "fallback_trim"
    fallback: bool
    qp_status: str  # solver status, "DAQP_X>PIQP_Y" when piqp ran after DAQP ("not_run": no QP)
    cost: float  # eq. (10) plus slack penalties of the returned plan
    max_slack: float  # largest soft-bound violation of the returned plan
    solve_time_s: float  # wall time of update + solve
    iterations: int  # of the last solver run
    solver: str = ""  # "daqp" or "piqp": whose answer u is ("" for a fallback plan or no QP)
    solver_fallback: bool = False  # DAQP did not report success; piqp's answer was used


class MpcController:
    """The paper's MPC with our envelope about ``dm.trim``; rotor speeds in [u_min, u_max].

    Soft bounds (``cfg.bounds`` from bounds.toml, the angle bands widened by
    ``cfg.cable_band_widening_deg`` and shrunk by ``cfg.bound_tightening_deg``, and
    ``envelope`` if enabled) act on predicted stages
    1..N; the per-tick rotor change bound (envelope) is hard and starts from the applied
    ``u_prev`` of the last tick.

    ``cfg.solver`` picks the formulation: "daqp" solves the condensed QP
    (:class:`flight.qp_condensed.CondensedQp`) and, when DAQP does not report success,
    the sparse one by piqp (:class:`TrackingQp`, flagged ``solver_fallback``); "piqp"
    solves the sparse one only. Both are built here, once.

    With ``safety`` (flight.safety_rows, controller.toml ``[safety] enabled``) the QP
    constrains the safety set instead of the alpha/beta bands: its rows are linearized each
    tick about the last plan shifted by one tick (the current state and ``u_prev`` before the
    first plan), soft like every state bound.
    """

    def __init__(
        self,
        dm: DiscreteModel,
        cfg: ControllerConfig,
        u_min: float,
        u_max: float,
        safety: SafetyRows | None = None,
    ):
        if not u_min < u_max:
            raise ValueError(f"u_min {u_min} must be below u_max {u_max}")
        self.horizon = cfg.horizon
        self.u_min, self.u_max = float(u_min), float(u_max)
        self._box_lo = np.full(np.shape(dm.trim.u), self.u_min)
        self._box_hi = np.full(np.shape(dm.trim.u), self.u_max)
        self._A, self._B = np.asarray(dm.A), np.asarray(dm.B)
        self._x_trim = np.asarray(dm.trim.x, float)
        self._u_trim = np.asarray(dm.trim.u, float)
        self._q, self._qf, self._r = cfg.q, cfg.qf, cfg.r
        env = cfg.envelope
        self.step_max = env.rotor_step_max_rad_s if env.enabled else None

        b, margin = cfg.bounds, cfg.band_margin_rad
        a_lo, a_hi = b.alpha_min_rad + margin, b.alpha_max_rad - margin
        b_lo, b_hi = b.beta_abs_min_rad + margin, b.beta_abs_max_rad - margin
        soft = [(X_P, b.payload_x_min_m, np.inf)]
        if safety is None:
            soft += [(ALPHA1, a_lo, a_hi), (ALPHA2, a_lo, a_hi)]
            soft += [(BETA1, b_lo, b_hi), (BETA2, -b_hi, -b_lo)]
        else:  # where the linear model about trim holds, not a safety proxy
            span = cfg.safety.cable_angle_span_rad
            trim = self._x_trim
            soft += [(i, trim[i] - span, trim[i] + span) for i in (ALPHA1, ALPHA2, BETA1, BETA2)]
        self.safety = safety
        n_lin = 0 if safety is None else safety.n_rows
        if env.enabled:
            rate = env.roll_pitch_rate_max_rad_s
            soft += [(i, -env.yaw_max_rad, env.yaw_max_rad) for i in (PSI1, PSI2)]
            soft += [(i, -rate, rate) for i in (DPHI1, DTHETA1, DPHI2, DTHETA2)]
        idx = np.array([k for k, _, _ in soft])
        self._soft_index = idx
        self._soft_lower = np.array([lo for _, lo, _ in soft]) - self._x_trim[idx]
        self._soft_upper = np.array([hi for _, _, hi in soft]) - self._x_trim[idx]

        problem = TrackingProblem(
            A=self._A,
            B=self._B,
            q=self._q,
            qf=self._qf,
            r=self._r,
            horizon=cfg.horizon,
            soft_index=idx,
            soft_lower=self._soft_lower,
            soft_upper=self._soft_upper,
            du_min=self.u_min - self._u_trim,
            du_max=self.u_max - self._u_trim,
            du_step_max=self.step_max,
            slack_l1=cfg.slack.l1_weight,
            slack_quadratic=cfg.slack.quadratic_weight,
            n_lin_rows=n_lin,
        )
        self.solver = cfg.solver
        self._piqp = TrackingQp(problem, cfg.piqp)
        self._daqp = CondensedQp(problem, cfg.daqp) if cfg.solver == "daqp" else None
        self._slack_l1 = cfg.slack.l1_weight
        self._slack_quadratic = cfg.slack.quadratic_weight
        self.qp_size = dict((self._daqp or self._piqp).size)
        self._plan_du: np.ndarray | None = None  # (N, 8) last solved input deviations
        self._plan_age = 0  # ticks since that plan was solved
        self._plan_x: np.ndarray | None = None  # (N+1, 26) last returned plan's states, absolute
        self._plan_u: np.ndarray | None = None  # (N, 8) its inputs, absolute
        self._lin: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # this tick's rows
        self._shift = np.zeros_like(self._x_trim)  # this tick's QP coordinates: true - shift

    def solve(
        self,
        x: np.ndarray,
        x_ref: np.ndarray,
        u_prev: np.ndarray,
        *,
        disturbance: np.ndarray | None = None,
        u_target: np.ndarray | None = None,
        shift: np.ndarray | None = None,
    ) -> ControlResult:
        """One tick: state ``x`` (26,), reference ``x_ref`` (N+1, 26) with row t at tick t,
        ``u_prev`` (8,) the applied rotor speeds of the last tick, rad/s.

        ``shift`` (26,): ``x`` and ``x_ref`` are the true states minus it (flight.offset_free
        moves the bands by a target's excess so); the safety rows keep the true geometry.

        Offset-free MPC: ``disturbance`` (26,) is a constant additive term d of the
        prediction model, x_{k+1} = A x_k + B u_k + d in deviations from trim (SI state
        units per tick); ``u_target`` (8,) absolute rotor speeds, rad/s, that R penalises
        deviations from. None: d = 0 and the trim speeds (the paper's MPC).
        """
        N = self.horizon
        x_ref = np.asarray(x_ref, float)
        if x_ref.shape != (N + 1, self._x_trim.size):
            raise ValueError(f"x_ref must have shape {(N + 1, self._x_trim.size)}")
        d = self._optional("disturbance", disturbance, self._x_trim.size)
        du_target = self._optional("u_target", u_target, self._u_trim.size)
        if du_target is not None:
            du_target = du_target - self._u_trim
        u_prev = np.asarray(u_prev, float)
        if u_prev.shape != self._u_trim.shape:
            raise ValueError(f"u_prev must have shape {self._u_trim.shape}, got {u_prev.shape}")
        dx0 = np.asarray(x, float) - self._x_trim
        dref = x_ref - self._x_trim
        du_prev = u_prev - self._u_trim
        lo, hi = self._window(u_prev)

        t0 = time.perf_counter()
        qp_status, iterations = "not_run", 0
        self._lin = None
        self._shift = np.zeros_like(self._x_trim) if shift is None else np.asarray(shift, float)
        if _all_finite(dx0, dref, du_prev, d, du_target, self._shift):
            lin = self._safety_rows(np.asarray(x, float) + self._shift, u_prev)
            failed = ""  # DAQP's status when it did not report success
            if self._daqp is not None:
                sol = self._daqp.solve(dx0, dref, du_prev, d, du_target, lin)
                if _usable(sol):
                    return self._solved(sol, lo, hi, t0, "daqp", sol.status)
                failed = sol.status
            sol = self._piqp.solve(dx0, dref, du_prev, d, du_target, lin)
            qp_status = f"{failed}>{sol.status}" if failed else sol.status
            iterations = sol.iterations
            if _usable(sol):
                return self._solved(sol, lo, hi, t0, "piqp", qp_status, bool(failed))
        solve_time = time.perf_counter() - t0
        return self._fallback(dx0, dref, lo, hi, qp_status, solve_time, iterations, d, du_target)

    def _safety_rows(self, x: np.ndarray, u_prev: np.ndarray):
        """This tick's safety rows (None without ``safety``), about the last plan shifted by
        one tick (its last stage repeated), or about ``x`` and ``u_prev`` before a plan (true
        states); in the QP's coordinates, the true state minus this tick's shift."""
        if self.safety is None:
            self._lin = None
            return None
        N = self.horizon
        if self._plan_x is None or self._plan_u is None:
            x_lin, u_lin = np.tile(x, (N, 1)), np.tile(u_prev, (N, 1))
        else:
            stage = np.minimum(np.arange(2, N + 2), N)  # stage t of this tick: t + 1 of the last
            x_lin, u_lin = self._plan_x[stage], self._plan_u[stage - 1]
        cx, cu, lower = self.safety.rows(x_lin, u_lin)
        self._lin = (cx, cu, lower - cx @ self._shift)  # Cx (dx' + shift) + Cu du >= lower
        return self._lin

    def forget_trajectory(self) -> None:
        """A new flight: the next tick linearizes the safety rows about its own state, and a
        failed solve falls back to trim, not to the last flight's plan."""
        self._plan_x = self._plan_u = None
        self._plan_du, self._plan_age = None, 0

    def _keep_plan(self, predicted: np.ndarray, du: np.ndarray) -> None:
        """The returned plan (QP coordinates) as true absolute states: the next tick's
        linearization trajectory."""
        self._plan_x, self._plan_u = predicted + self._shift, self._u_trim + du

    def _solved(self, sol, lo, hi, t0, solver, qp_status, solver_fallback=False):
        """A solved tick: the plan's first move (within the first-move window) and the plan."""
        solve_time = time.perf_counter() - t0
        self._plan_du, self._plan_age = sol.du.copy(), 0
        self._keep_plan(self._x_trim + sol.dx, sol.du)
        return ControlResult(
            u=np.clip(self._u_trim + sol.du[0], lo, hi),
            predicted_states=self._x_trim + sol.dx,
            status="solved",
            fallback=False,
            qp_status=qp_status,
            cost=sol.cost,
            max_slack=float(sol.slack.max(initial=0.0)),
            solve_time_s=solve_time,
            iterations=sol.iterations,
            solver=solver,
            solver_fallback=solver_fallback,
        )

    @staticmethod
    def _optional(name: str, value, size: int) -> np.ndarray | None:
        """``value`` as a float (size,) array, None kept; a wrong shape raises ValueError."""
        if value is None:
            return None
        arr = np.asarray(value, float)
        if arr.shape != (size,):
            raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
        return arr

    def _window(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Allowed first move: rotor box, intersected with the per-tick change bound when
        that is possible (a non-finite or out-of-box u_prev falls back to the box alone)."""
        lo, hi = self._box_lo, self._box_hi  # (8,), never written
        if self.step_max is None:
            return lo, hi
        prev = (
            u_prev if _all_finite(u_prev) else np.where(np.isfinite(u_prev), u_prev, self._u_trim)
        )
        slo, shi = np.maximum(lo, prev - self.step_max), np.minimum(hi, prev + self.step_max)
        empty = slo > shi  # u_prev outside the box by more than a step: nearest box point
        if not empty.any():
            return slo, shi
        nearest = np.clip(prev, lo, hi)
        return np.where(empty, nearest, slo), np.where(empty, nearest, shi)

    def _fallback(
        self, dx0, dref, lo, hi, qp_status, solve_time, iterations, d, du_target
    ) -> ControlResult:
        """The previous plan shifted by one more tick (trim once it runs out), rolled out on
        the linear model (with ``d`` when finite) from the current state (zeros if that
        state is not finite)."""
        N, m = self.horizon, self._u_trim.size
        du = np.zeros((N, m))
        self._plan_age += 1
        shifted = self._plan_du is not None and self._plan_age < N
        if shifted:
            rest = self._plan_du[self._plan_age :]
            du[: len(rest)] = rest
        u0 = np.clip(self._u_trim + du[0], lo, hi)
        du[0] = u0 - self._u_trim
        dx = np.zeros((N + 1, self._x_trim.size))
        dx[0] = np.where(np.isfinite(dx0), dx0, 0.0)
        for t in range(N):
            dx[t + 1] = self._A @ dx[t] + self._B @ du[t]
            if d is not None:
                dx[t + 1] += np.where(np.isfinite(d), d, 0.0)
        if du_target is not None:
            du_target = np.where(np.isfinite(du_target), du_target, 0.0)
        self._keep_plan(self._x_trim + dx, du)
        return ControlResult(
            u=u0,
            predicted_states=self._x_trim + dx,
            status="fallback_shifted" if shifted else "fallback_trim",
            fallback=True,
            qp_status=qp_status,
            cost=self._plan_cost(dx, du, np.where(np.isfinite(dref), dref, 0.0), du_target),
            max_slack=float(self._violations(dx, du).max(initial=0.0)),
            solve_time_s=solve_time,
            iterations=iterations,
        )

    def _violations(self, dx: np.ndarray, du: np.ndarray) -> np.ndarray:
        """Soft-bound and safety-row violations (>= 0) of stages 1..N of a plan in deviations."""
        v = dx[1:, self._soft_index]
        over = np.maximum(np.maximum(self._soft_lower - v, v - self._soft_upper), 0.0)
        if self._lin is None:
            return over
        return np.hstack([over, lin_violation(self._lin, dx, du)])

    def _plan_cost(self, dx, du, dref, du_target=None) -> float:
        """Eq. (10) plus the slack penalties, for a plan in deviations (R on du - du_target)."""
        e = dx - dref
        q, qf, r = np.diag(self._q), np.diag(self._qf), np.diag(self._r)
        eu = du if du_target is None else du - du_target
        cost = float(np.sum(e[:-1] ** 2 * q) + np.sum(e[-1] ** 2 * qf) + np.sum(eu**2 * r))
        s = self._violations(dx, du)
        return cost + float(self._slack_l1 * s.sum() + self._slack_quadratic * np.sum(s**2))


def _all_finite(*arrays: np.ndarray | None) -> bool:
    """Every entry of the arrays (None skipped) is finite: one sum each, which is NaN or
    inf if any entry is (or, conservatively, if the entries overflow: |sum| > 1e308)."""
    return all(a is None or math.isfinite(a.sum()) for a in arrays)


def _usable(sol: QpSolution) -> bool:
    """The solver reports success and its plan is finite."""
    return sol.solved and _all_finite(sol.dx, sol.du)
