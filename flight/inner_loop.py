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

Gust rejection (issue 21), each optional (controller.toml ``[inner_loop]``); with all of them

    u = clip(u_plan + u_f + K (x_nom(j h) + x_f - x) + K_w (u_plan + u_f - w), ...)

with (x_f, u_f) the feedforward's rest point and w the loop's rotor-speed estimate:

- **A rotor lag in the gain's model** (``rotor_lag_s``): K (8, 34) is the LQR of the model
  with first-order rotors of that time constant, fed back on the state and on the loop's own
  estimate of the rotor speeds (its commands through the same lag). The plant's lag is not
  known (0-60 ms in the robustness table); a gain designed for one in the middle keeps a
  stiff payload loop stable across it where the lag-free gain with the same weights does not.
- **Force feedforward** (``observer``, flight.force_observer; ``rest_map``, flight.target):
  the forces beyond the MPC's disturbance, estimated every step, move the tracked state to
  the rest point that cancels them (cable and Euler angles, rotor speeds): the loop answers a
  gust within the tick instead of at the next one.
- **A tube nominal** (``tube_reset_m``): the MPC plans from the nominal state the loop keeps
  (its own prediction, not reset to the measured state each tick), so the loop's feedback,
  not the 5 Hz replanning, holds the vehicle on the plan; the nominal restarts from the
  measured state when the payload is more than ``tube_reset_m`` from it.
- **The command delay** (real time, ``command_delay_steps`` 1): a command takes effect one
  inner period after its state, so the gain is the LQR of the model that also holds the
  command in effect until then, K (8, 42), and adds K_h (u_plan + u_f - u_held), u_held the
  command sent last.

Pure: no bus, no clock. Shapes: states (26,) in the paper order, inputs (8,) rad/s.
"""

from __future__ import annotations

import numpy as np

from flight.design_memo import expm, solve_discrete_are
from flight.force_observer import ForceObserver
from flight.linearize import DiscreteModel, discretize
from flight.observer import rate_rows
from flight.target import ANGLES

PAYLOAD_POSITION = np.array([0, 2, 4])


def _held_command(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The discrete model (a, b) with its input held one period (real time: a command takes
    effect one inner period after the state it answers): state [z, the command in effect],
    z+ = a z + b u_held, u_held+ = u."""
    n, m = b.shape
    a_held = np.block([[a, b], [np.zeros((m, n + m))]])
    return a_held, np.vstack([np.zeros((n, m)), np.eye(m)])


def _lqr(a, b, q_diag, r_diag) -> np.ndarray:
    """K of the discrete LQR of (a, b), Q = diag(q_diag, 0 ...) (the states past q_diag
    unweighted), R = diag(r_diag)."""
    q = np.diag(np.concatenate([q_diag, np.zeros(a.shape[0] - len(q_diag))]))
    r = np.diag(r_diag)
    p = solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


def _weights(dm: DiscreteModel, q_diag, r_diag) -> tuple[np.ndarray, np.ndarray]:
    n, m = dm.Bc.shape
    q_diag, r_diag = np.asarray(q_diag, float), np.asarray(r_diag, float)
    if q_diag.shape != (n,) or r_diag.shape != (m,):
        raise ValueError("inner loop: q_diag needs 26 entries and r_diag 8")
    return q_diag, r_diag


def inner_gain(
    dm: DiscreteModel, period_s: float, q_diag, r_diag, delay_steps: int = 0
) -> np.ndarray:
    """Discrete LQR gain K (8, 26) of the linear model (``dm.Ac``, ``dm.Bc``) at ``period_s``;
    with ``delay_steps`` 1, K (8, 34) on [x, the command held until the next step]."""
    q_diag, r_diag = _weights(dm, q_diag, r_diag)
    a, b = discretize(dm.Ac, dm.Bc, period_s)
    if delay_steps:
        a, b = _held_command(a, b)
    return _lqr(a, b, q_diag, r_diag)


def lagged_inner_gain(
    dm: DiscreteModel, period_s: float, q_diag, r_diag, rotor_lag_s: float, delay_steps: int = 0
) -> np.ndarray:
    """Discrete LQR gain K at ``period_s`` of the linear model with first-order rotors (time
    constant ``rotor_lag_s``): state [x (26), rotor speeds (8)], the rotor speeds unweighted,
    K (8, 34); with ``delay_steps`` 1 also the command held until the next step, K (8, 42)."""
    q_diag, r_diag = _weights(dm, q_diag, r_diag)
    n, m = dm.Bc.shape
    ac = np.zeros((n + m, n + m))
    ac[:n, :n], ac[:n, n:], ac[n:, n:] = dm.Ac, dm.Bc, -np.eye(m) / rotor_lag_s
    bc = np.zeros((n + m, m))
    bc[n:] = np.eye(m) / rotor_lag_s
    a, b = discretize(ac, bc, period_s)
    if delay_steps:
        a, b = _held_command(a, b)
    return _lqr(a, b, q_diag, r_diag)


class InnerLoop:
    """Ancillary feedback at ``period_s`` under an MPC ticking every ``control_period_s``.

    ``dm``: the MPC's model about trim; ``q_diag`` (26,), ``r_diag`` (8,): the inner LQR's
    weights (SI state units, (rad/s)^-2); ``max_correction_rad_s``: the largest change the
    loop makes to the plan's rotor speeds; ``u_min``, ``u_max``: rotor limits, rad/s;
    ``rotor_lag_s``, ``observer``, ``rest_map`` (18, 13), ``tube_reset_m``: the gust
    rejection of the module's docstring (0 / None: off); ``rest_limit_rad``: the feedforward's
    rest point is scaled down to at most this angle shift (the linear model's range: uncapped,
    0.2 N gusts drove it to 30 deg and diverged); ``command_delay_steps``: 1 in real time,
    where a command takes effect one inner period after the state it answers: the gain is
    designed with that delay (the command in effect until then is a state it feeds back;
    with the lockstep gain a stiff payload loop is unstable there on the lag-free plant), and
    the rotor and force estimates pair each state with the command in effect before it.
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
        rotor_lag_s: float = 0.0,
        observer: ForceObserver | None = None,
        rest_map: np.ndarray | None = None,
        tube_reset_m: float | None = None,
        rest_limit_rad: float = np.inf,
        command_delay_steps: int = 0,
    ):
        steps = round(control_period_s / period_s)
        if steps < 1 or abs(steps * period_s - control_period_s) > 1e-9:
            raise ValueError(
                f"inner loop: {period_s} s does not divide the control period {control_period_s} s"
            )
        if rotor_lag_s < 0 or (tube_reset_m is not None and tube_reset_m <= 0):
            raise ValueError("inner loop: rotor_lag_s must be >= 0 and tube_reset_m > 0")
        if rest_map is not None and observer is None:
            raise ValueError("inner loop: the force feedforward needs the force observer")
        self.period_s = float(period_s)
        self.steps = steps  # inner steps per MPC tick
        n, m = dm.Bc.shape
        self._rotor_gain: np.ndarray | None = None  # K on the rotor-speed estimate (8, 8)
        self._held_gain: np.ndarray | None = None  # K on the command held until then (8, 8)
        if command_delay_steps not in (0, 1):
            raise ValueError("inner loop: command_delay_steps is 0 (lockstep) or 1 (real time)")
        if rotor_lag_s > 0:
            k = lagged_inner_gain(dm, period_s, q_diag, r_diag, rotor_lag_s, command_delay_steps)
            self.gain, self._rotor_gain = k[:, :n], k[:, n : n + m]
            self._lag = float(np.exp(-period_s / rotor_lag_s))
        else:
            k = inner_gain(dm, period_s, q_diag, r_diag, command_delay_steps)
            self.gain = k[:, :n]
            self._lag = 0.0
        if command_delay_steps:
            self._held_gain = k[:, -m:]
        self.max_correction = float(max_correction_rad_s)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.observer = observer
        self._rest_map = None if rest_map is None else np.asarray(rest_map, float)
        self.tube_reset_m = tube_reset_m
        self.rest_limit_rad = float(rest_limit_rad)
        self._delay = command_delay_steps
        self._x_trim = np.asarray(dm.trim.x, float)
        self._u_trim = np.asarray(dm.trim.u, float)
        inputs = np.hstack([dm.Bc, rate_rows(n)])  # [u, d] enter as a held input
        block = np.zeros((n + inputs.shape[1],) * 2)
        block[:n, :n], block[:n, n:] = dm.Ac, inputs
        # Phi(j h) of [[Ac, [Bc E]], [0, 0]] for j = 0 .. steps: the nominal within a tick
        # and (j = steps) where it ends, the next tick's tube nominal
        phis = [expm(block * period_s * j) for j in range(steps + 1)]
        self._a = np.array([p[:n, :n] for p in phis])  # (steps + 1, 26, 26)
        self._b = np.array([p[:n, n:] for p in phis])  # (steps + 1, 26, 8 + 13)
        self._n_d = inputs.shape[1] - m
        self._nominal: np.ndarray | None = None  # (steps, 26) of the current tick
        self._tube_next: np.ndarray | None = None  # (26,) where the tick's nominal ends
        self._u_plan: np.ndarray | None = None
        self.tube_resets = 0  # tube nominals restarted from the measured state
        self.clear()

    def plan_state(self, x) -> np.ndarray:
        """The state (26,) the MPC plans the next tick from: the tube nominal where the tick
        ends (the measured ``x`` without a tube, before the first tick, or when the payload
        is more than ``tube_reset_m`` from the nominal: then it restarts there)."""
        x = np.asarray(x, float)
        z = self._tube_next
        if self.tube_reset_m is None or z is None:
            return x
        if np.max(np.abs(z[PAYLOAD_POSITION] - x[PAYLOAD_POSITION])) > self.tube_reset_m:
            self.tube_resets += 1
            self._tube_next = None
            return x
        return z

    def start_tick(self, x_tick, u_plan, disturbance=None, x=None) -> np.ndarray | None:
        """A new MPC tick planned from state ``x_tick`` (26,) (:meth:`plan_state`) with first
        move ``u_plan`` (8,) rad/s and the prediction model's disturbance (13,) (None: zero).
        ``x``: the measured state at the tick, answered with the command (8,) rad/s for
        step 0 that this returns (None: returns None, the tick's move goes out unchanged at
        step 0, as in real time). The force observer estimates what acts beyond
        ``disturbance``."""
        d = np.zeros(self._n_d) if disturbance is None else np.asarray(disturbance, float)
        u_plan = np.asarray(u_plan, float)
        v = np.concatenate([u_plan - self._u_trim, d])
        dx = np.asarray(x_tick, float) - self._x_trim
        nominal = self._x_trim + self._a @ dx + self._b @ v
        self._nominal, self._tube_next = nominal[: self.steps], nominal[self.steps]
        if not np.all(np.isfinite(self._tube_next)):
            self._tube_next = None
        self._u_plan = u_plan.copy()
        self._d_plan = d.copy()
        self._sent_sum, self._sent = np.zeros(len(self._u_trim)), 0
        if x is not None:
            return self.command(x, 0)
        # real time: the tick's own move goes out at step 0 and counts in the tick's mean,
        # but the inner command for the first state replaces it at its apply time: in the
        # delay chain (rotor and force estimates) it is that command, recorded then
        self._sent_sum += self._u_plan
        self._sent += 1
        return None

    def applied_mean(self) -> np.ndarray | None:
        """The mean rotor speeds (8,) rad/s sent since the tick began (its first move and every
        :meth:`command` since): what the plant flew over the period, for the next tick's
        disturbance observer and rotor-step bound; None before a tick."""
        return None if self._u_plan is None or not self._sent else self._sent_sum / self._sent

    @property
    def active(self) -> bool:
        """True once a tick has started (until :meth:`clear`)."""
        return self._u_plan is not None

    def clear(self) -> None:
        """Forget the plan, the tube, the rotor and force estimates (disarm, reset, a flight)."""
        self._nominal = self._u_plan = self._tube_next = None
        self._d_plan = np.zeros(self._n_d)  # the tick's disturbance (13,)
        self._rotors: np.ndarray | None = None  # estimated rotor speeds - trim (8,)
        self._previous: np.ndarray | None = None  # real time: the command before the last
        self._sent = 0
        self._sent_sum = np.zeros(len(self._u_trim))
        if self.observer is not None:
            self.observer.reset()

    def nominal(self, step: int) -> np.ndarray:
        """The planned state (26,) ``step`` inner periods after the tick."""
        if self._nominal is None:
            raise RuntimeError("inner loop: no tick started")
        return self._nominal[step]

    def command(self, x, step: int, x_ref=None) -> np.ndarray:
        """Rotor speeds (8,) rad/s for state ``x`` (26,) ``step`` inner periods after the tick
        (0 <= step < steps); the plan's move unchanged where ``x`` is not finite. ``x_ref``:
        the planned state (26,) of ``x``'s time when it is not the tick's (real time: the state
        a period before the tick, on the plan it was flown on); default the tick's at ``step``."""
        if self._u_plan is None or self._nominal is None:
            raise RuntimeError("inner loop: no tick started")
        if not 0 <= step < self.steps:
            raise ValueError(f"inner loop: step {step} outside 0..{self.steps - 1}")
        x = np.asarray(x, float)
        u_ref = self._u_plan
        x_ref = self._nominal[step] if x_ref is None else np.asarray(x_ref, float)
        # (a non-finite state too: the observer skips it and starts a new pair after it)
        excess = None if self.observer is None else self.observer.update(x, self._d_plan)
        if np.all(np.isfinite(x)):
            if excess is not None and self._rest_map is not None:
                rest = self._rest_map @ excess
                largest = np.max(np.abs(rest[: ANGLES.size]))
                if largest > self.rest_limit_rad:
                    rest *= self.rest_limit_rad / largest
                x_ref = x_ref.copy()
                x_ref[ANGLES] += rest[: ANGLES.size]
                u_ref = u_ref + rest[ANGLES.size :]
            correction = self.gain @ (x_ref - x)
            if self._rotor_gain is not None:
                if self._rotors is None:
                    self._rotors = u_ref - self._u_trim
                correction += self._rotor_gain @ (u_ref - self._u_trim - self._rotors)
            if self._held_gain is not None and self._previous is not None:
                correction += self._held_gain @ (u_ref - self._previous)
            correction = np.clip(correction, -self.max_correction, self.max_correction)
            u = np.clip(u_ref + correction, self.u_min, self.u_max)
        else:
            u = self._u_plan.copy()
        self._record(u)
        return u

    def _record(self, u: np.ndarray) -> None:
        """``u`` (8,) was sent: the tick's mean, the rotor and force estimates."""
        in_effect = u
        if self._delay:
            in_effect = u if self._previous is None else self._previous
            self._previous = u
        if self._rotor_gain is not None and self._rotors is not None:
            self._rotors = self._lag * self._rotors + (1.0 - self._lag) * (in_effect - self._u_trim)
        if self.observer is not None:
            self.observer.sent(in_effect)
        self._sent_sum += u
        self._sent += 1
