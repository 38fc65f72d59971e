"""The fast loop under the 5 Hz MPC: an ancillary feedback that keeps the vehicle on the plan.

Tube-MPC style. At each MPC tick the plan's first move ``u_plan`` (8,) rad/s is held for one
control period on the MPC's own prediction model (the linear model about trim plus the
offset-free disturbance estimate ``d`` (13,), generalized accelerations); that gives the
nominal state ``x_nom(j h)`` at every inner step j = 0 .. n-1 (h = the inner period). Between
ticks the inner loop answers every state ``x`` (26,) with

    u = clip(u_plan + K (x_nom(j h) - x), u_plan -+ max_correction, [u_min, u_max])

where K (8, 26) is the discrete LQR gain of the same linear model at h. The MPC's prediction
is what the inner loop tracks, so the two agree by construction: on the model the correction
is zero and the cascade flies exactly the MPC's plan; off the model (inertia, motor lag,
gusts) the attitude and swing errors are fed back every h instead of once per period.

Pure: no bus, no clock. Shapes: states (26,) in the paper order, inputs (8,) rad/s.
"""

from __future__ import annotations

import numpy as np

from flight.design_memo import expm, solve_discrete_are
from flight.linearize import DiscreteModel, discretize
from flight.observer import rate_rows


def inner_gain(dm: DiscreteModel, period_s: float, q_diag, r_diag) -> np.ndarray:
    """Discrete LQR gain K (8, 26) of the linear model (``dm.Ac``, ``dm.Bc``) at ``period_s``."""
    a, b = discretize(dm.Ac, dm.Bc, period_s)
    q = np.diag(np.asarray(q_diag, float))
    r = np.diag(np.asarray(r_diag, float))
    if q.shape != a.shape or r.shape != (b.shape[1],) * 2:
        raise ValueError("inner loop: q_diag needs 26 entries and r_diag 8")
    p = solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


class InnerLoop:
    """Ancillary feedback at ``period_s`` under an MPC ticking every ``control_period_s``.

    ``dm``: the MPC's model about trim; ``q_diag`` (26,), ``r_diag`` (8,): the inner LQR's
    weights (SI state units, (rad/s)^-2); ``max_correction_rad_s``: the largest change the
    loop makes to the plan's rotor speeds; ``u_min``, ``u_max``: rotor limits, rad/s.
    """

    def __init__(
        self,
        dm: DiscreteModel,
        period_s: float,
        control_period_s: float,
        q_diag,
        r_diag,
        max_correction_rad_s: float,
        u_min: float,
        u_max: float,
    ):
        steps = round(control_period_s / period_s)
        if steps < 1 or abs(steps * period_s - control_period_s) > 1e-9:
            raise ValueError(
                f"inner loop: {period_s} s does not divide the control period {control_period_s} s"
            )
        self.period_s = float(period_s)
        self.steps = steps  # inner steps per MPC tick
        self.gain = inner_gain(dm, period_s, q_diag, r_diag)
        self.max_correction = float(max_correction_rad_s)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self._x_trim = np.asarray(dm.trim.x, float)
        self._u_trim = np.asarray(dm.trim.u, float)
        n, m = dm.Bc.shape
        inputs = np.hstack([dm.Bc, rate_rows(n)])  # [u, d] enter as a held input
        block = np.zeros((n + inputs.shape[1],) * 2)
        block[:n, :n], block[:n, n:] = dm.Ac, inputs
        # Phi(j h) of [[Ac, [Bc E]], [0, 0]] for j = 0 .. steps-1: the nominal within a tick
        phis = [expm(block * period_s * j) for j in range(steps)]
        self._a = np.array([p[:n, :n] for p in phis])  # (steps, 26, 26)
        self._b = np.array([p[:n, n:] for p in phis])  # (steps, 26, 8 + 13)
        self._nominal: np.ndarray | None = None  # (steps, 26) of the current tick
        self._u_plan: np.ndarray | None = None
        self._sent_sum = np.zeros(len(self._u_trim))  # rotor speeds sent this tick, summed
        self._sent = 0

    def start_tick(self, x_tick, u_plan, disturbance=None) -> None:
        """A new MPC tick from state ``x_tick`` (26,) with first move ``u_plan`` (8,) rad/s and
        the prediction model's disturbance estimate (13,) (None: zero)."""
        d = np.zeros(self._b.shape[2] - len(self._u_trim)) if disturbance is None else disturbance
        v = np.concatenate([np.asarray(u_plan, float) - self._u_trim, np.asarray(d, float)])
        dx = np.asarray(x_tick, float) - self._x_trim
        self._nominal = self._x_trim + self._a @ dx + self._b @ v
        self._u_plan = np.asarray(u_plan, float).copy()
        self._sent_sum, self._sent = self._u_plan.copy(), 1  # the tick's own command, step 0

    def applied_mean(self) -> np.ndarray | None:
        """The mean rotor speeds (8,) rad/s sent since the tick began (its first move and every
        :meth:`command` since): what the plant flew over the period, for the next tick's
        disturbance observer and rotor-step bound; None before a tick."""
        return None if self._u_plan is None else self._sent_sum / self._sent

    @property
    def active(self) -> bool:
        """True once a tick has started (until :meth:`clear`)."""
        return self._u_plan is not None

    def clear(self) -> None:
        """Forget the plan (disarm, reset, a new flight)."""
        self._nominal = self._u_plan = None
        self._sent = 0

    def nominal(self, step: int) -> np.ndarray:
        """The planned state (26,) ``step`` inner periods after the tick."""
        if self._nominal is None:
            raise RuntimeError("inner loop: no tick started")
        return self._nominal[step]

    def command(self, x, step: int) -> np.ndarray:
        """Rotor speeds (8,) rad/s for state ``x`` (26,) ``step`` inner periods after the tick
        (0 <= step < steps); the plan's move unchanged where ``x`` is not finite."""
        if self._u_plan is None or self._nominal is None:
            raise RuntimeError("inner loop: no tick started")
        if not 0 <= step < self.steps:
            raise ValueError(f"inner loop: step {step} outside 0..{self.steps - 1}")
        x = np.asarray(x, float)
        if np.all(np.isfinite(x)):
            correction = np.clip(
                self.gain @ (self._nominal[step] - x), -self.max_correction, self.max_correction
            )
            u = np.clip(self._u_plan + correction, self.u_min, self.u_max)
        else:
            u = self._u_plan.copy()
        self._sent_sum += u
        self._sent += 1
        return u
