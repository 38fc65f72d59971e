"""The control laws behind one protocol: the law owns its horizon and time grid.

``law.control(x, reference, t_s, u_prev) -> ControlResult``: x (26,) the paper state at sim
time ``t_s`` (s), ``reference(t) -> (payload position (3,), velocity (3,))`` at absolute sim
time t, u_prev (8,) the rotor speeds applied last tick (rad/s). Each law samples the reference
on its own grid (``horizon_steps`` + 1 points ``period_s`` apart); the LQR uses only the point
at ``t_s`` and reports no prediction.

With ``[offset_free] enabled`` (the default; off in ``--preset paper``) the MPC is the
offset-free one (flight.offset_free: disturbance observer + steady-state target around the
same MpcController), behind the same call, and its ``predictor`` is the offset-free model
(the real-time prediction to a command's apply time: flight.rt_schedule).
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np

from flight.horizon import ReferenceSource, reference_horizon
from flight.lqr import LqrController
from flight.mpc import ControlResult, MpcController
from flight.observer import DisturbanceObserver
from flight.offset_free import OffsetFreeMpc
from flight.rt_schedule import Predictor
from flight.safety_rows import SafetyRows
from flight.target import ANGLES, SteadyStateTarget, TargetBand


class ControlLaw(Protocol):
    """What the flight node needs of a control law."""

    name: str  # a key of messages.dialect.CONTROLLER_IDS
    period_s: float  # the control period the law's model is discretised at
    horizon_steps: int  # prediction steps N (0: no prediction)
    trim_u: np.ndarray  # (8,) rad/s
    # the law's own model for the real-time prediction to a command's apply time
    # (CommandSchedule.predict_to); None: the fc's nominal predictor
    predictor: Predictor | None
    # whether the law plans from the inner loop's tube nominal (``x_plan``); False: it acts
    # on the measured state, and the inner loop's nominal starts from that state
    plans_from_tube: bool

    def disturbance(self) -> np.ndarray | None:
        """The prediction model's disturbance estimate d (13,), generalized accelerations
        (flight.observer); None: the law's model has none (the inner loop's plan)."""
        ...

    def control(
        self,
        x: np.ndarray,
        reference: ReferenceSource,
        t_s: float,
        u_prev: np.ndarray,
        x_plan: np.ndarray | None = None,
        learn: bool = True,
    ) -> ControlResult:
        """``x_plan``: the state to plan from (the inner loop's tube nominal; None: ``x``);
        ``x`` is what the law's observer learns from (``learn`` False: nothing; real time
        feeds it with :meth:`observe`)."""
        ...

    def observe(self, x: np.ndarray, predicted: np.ndarray, duration_s: float) -> None:
        """Real time: a measured state ``x`` (26,) against the law's prediction of it
        (``predictor``) from the last one, ``duration_s`` before: what its observer learns
        from (nothing without one)."""
        ...

    def reset(self) -> None:
        """A new flight (a reset, a parked or restarted simulator): forget what the last
        flight taught the law (its disturbance estimate, the trajectory it linearized about)."""
        ...


class MpcLaw:
    """The MPC: the reference over its N + 1 grid points, then one QP."""

    name = "mpc"
    plans_from_tube = True

    def __init__(self, mpc: MpcController | OffsetFreeMpc, trim_x, trim_u, period_s: float):
        self.mpc = mpc
        self.trim_x = np.asarray(trim_x, dtype=float)
        self.trim_u = np.asarray(trim_u, dtype=float)
        self.period_s = float(period_s)

    @property
    def horizon_steps(self) -> int:
        return self.mpc.horizon

    @property
    def predictor(self) -> Predictor | None:
        """The offset-free MPC's model with its disturbance estimate; None for the plain MPC."""
        return self.mpc.predict if isinstance(self.mpc, OffsetFreeMpc) else None

    def disturbance(self) -> np.ndarray | None:
        return self.mpc.observer.estimate if isinstance(self.mpc, OffsetFreeMpc) else None

    def reset(self) -> None:
        if isinstance(self.mpc, OffsetFreeMpc):
            self.mpc.reset()
        else:
            self.mpc.forget_trajectory()

    def control(self, x, reference: ReferenceSource, t_s: float, u_prev, x_plan=None, learn=True):
        x_ref = reference_horizon(reference, t_s, self.mpc.horizon, self.period_s, self.trim_x)
        if isinstance(self.mpc, OffsetFreeMpc):
            return self.mpc.solve(x, x_ref, u_prev, x_plan, learn)
        return self.mpc.solve(x if x_plan is None else x_plan, x_ref, u_prev)

    def observe(self, x, predicted, duration_s: float) -> None:
        if isinstance(self.mpc, OffsetFreeMpc):
            self.mpc.observer.observe(x, predicted, duration_s)


class LqrLaw:
    """Clipped LQR on the reference at the tick's time."""

    name = "lqr"
    plans_from_tube = False  # its u is for the measured x: a nominal from x_plan is not its
    horizon_steps = 0
    predictor = None

    def __init__(self, lqr: LqrController, trim_x, period_s: float):
        self.lqr = lqr
        self.trim_x = np.asarray(trim_x, dtype=float)
        self.trim_u = lqr.u_trim
        self.period_s = float(period_s)

    def disturbance(self) -> np.ndarray | None:
        return None

    def reset(self) -> None:
        """Nothing to forget: the LQR keeps no state between ticks."""

    def observe(self, x, predicted, duration_s: float) -> None:
        """Nothing to learn: no observer."""

    def control(self, x, reference: ReferenceSource, t_s: float, u_prev, x_plan=None, learn=True):
        """The clipped LQR on the measured ``x`` (``x_plan`` unused: the pilot passes none;
        ``learn``: no observer)."""
        start = time.perf_counter()
        x_ref = reference_horizon(reference, t_s, 0, self.period_s, self.trim_x)[0]
        u = self.lqr.control(x, x_ref)
        return ControlResult(
            u=u,
            predicted_states=None,
            status="solved",
            fallback=False,
            qp_status="not_run",
            cost=float("nan"),
            max_slack=0.0,
            solve_time_s=time.perf_counter() - start,
            iterations=0,
        )


def target_band(dm, cfg) -> TargetBand:
    """The QP's alpha/beta bands (bounds.toml widened and tightened as the MPC's) shrunk by
    ``[offset_free] target_band_margin_deg``, as deviations of the target's cable angles
    from trim."""
    b, margin = cfg.bounds, cfg.band_margin_rad + cfg.offset_free.target_band_margin_rad
    # target unknowns: ANGLES order (alpha1, beta1, phi1, theta1, psi1, alpha2, beta2, ...)
    where = np.array([0, 1, 5, 6])
    lower = np.array([b.alpha_min_rad, b.beta_abs_min_rad, b.alpha_min_rad, -b.beta_abs_max_rad])
    upper = np.array([b.alpha_max_rad, b.beta_abs_max_rad, b.alpha_max_rad, -b.beta_abs_min_rad])
    trim = np.asarray(dm.trim.x)[ANGLES[where]]
    return TargetBand(where, lower + margin - trim, upper - margin - trim)


def span_band(cfg) -> TargetBand:
    """With the safety set in the QP (no alpha/beta bands): the target's cable angles within
    ``[safety] target_angle_span_deg`` of trim, inside the QP's soft cable-angle span (the
    linear model's range). Free angles let quad mass x1.1's least-norm target sit past the
    span: the hover cycled at 8.5 mm RMSE (in process); a target at the span's edge (9.5 deg)
    left no room to move: the blended spiral 27.8 mm, 3.5 mm at 3 deg (cascade, in process)."""
    span = math.radians(cfg.safety.target_angle_span_deg)
    return TargetBand(np.array([0, 1, 5, 6]), np.full(4, -span), np.full(4, span))


def build_laws(dm, cfg, vehicle) -> dict[str, ControlLaw]:
    """Both laws on the same discrete model (period ``dm.dt_s``) and weights, by name."""
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    safety = SafetyRows(dm, vehicle, cfg.safety) if cfg.safety.enabled else None
    mpc: MpcController | OffsetFreeMpc = MpcController(dm, cfg, lo, hi, safety)
    if cfg.offset_free.enabled:
        observer = DisturbanceObserver(
            dm, cfg.offset_free.disturbance_time_constant_s, cfg.offset_free.max_innovation
        )
        band = span_band(cfg) if safety is not None else target_band(dm, cfg)
        target = SteadyStateTarget(dm, cfg.q_diag, cfg.r_diag, band=band)
        mpc = OffsetFreeMpc(mpc, observer, target, dm.trim.u)
    laws: list[ControlLaw] = [
        MpcLaw(mpc, dm.trim.x, dm.trim.u, dm.dt_s),
        LqrLaw(LqrController(dm, cfg.q_diag, cfg.r_diag, lo, hi), dm.trim.x, dm.dt_s),
    ]
    return {law.name: law for law in laws}
