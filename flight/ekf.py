"""The fc's state estimator: an EKF of the paper's 26-state and the IMU biases, on IMU and mocap.

Pure: no bus, no clock. Frames: world z up; body FLU; quaternions scalar-first body->world.

State ``z`` (52,): the paper's x (26, flight.model order), the gyro biases (6, rad/s, body
FLU, quad 1 then quad 2), the accelerometer biases (6, m/s^2, the same), a disturbance d (13,)
and the quads' mass (kg, both; a random walk: see below): a generalized acceleration on each
coordinate (m/s^2, rad/s^2) added to the model's, a random walk: it takes up what the model
gets wrong (mass, inertia, wind), as the offset-free MPC's disturbance does, so a wrong model
biases neither the velocities nor the innovations (without it quad mass x1.1 ran the
gate shut and the payload out of the geofence, in-process). Inputs: the rotor speeds (8,) rad/s the fc commanded, each
from its ``time_us`` on (the simulator holds a command until the next).

- **Prediction** on the IMU grid: the nonlinear model (:class:`flight.model.PaperModel`,
  RK4) with the commanded rotor speeds and the state's quad mass; the covariance with the
  linear model about trim (``expm(Ac h)``; the mass's column by a finite difference of the
  step) and white accelerations on every coordinate (``accel_noise_*``) plus the biases' and
  the mass's random walks. The mass is there because d cannot follow a thrust-to-mass error:
  it acts in proportion to every thrust change the 100 Hz inner loop makes, so the estimate
  lagged the commanded corrections (quad mass x1.1 flew the closed loop 1.39x the truth-fed
  offline; with the true mass in the model 1.07x).
- **Gyro** at its own rate (HIGHRES_IMU, every sample): ``omega = W(phi, theta) deta + b``.
- **Accelerometer** (every ``accelerometer_every``-th sample; with the payload marker seen at
  the start only if ``accelerometer_with_marker``): the specific force
  ``R^T (a_Q + g e_z) + b_a`` of each quad, its acceleration from the model's (thrust and
  cable tension, plus d) with the rotor speeds commanded; gated at ``gate_accelerometer``.
  It sees the cable's direction in the quad's body axes, hence the payload's swing about the
  line between the quads, which the quads' poses show only through the cable dynamics.
- **Motion capture** (TANDEM_MOCAP) at its capture time: each quad's position
  ``xi_P + L rho(alpha, beta)`` and ZYX Euler angles, the payload marker's position. A frame
  arrives its latency after its capture: the filter goes back to the stored posterior at the
  capture time, fuses it and re-runs the stored IMU steps after it (a rewind of a few steps),
  so every measurement is applied at its own time stamp.
- **Gating**: a body (or an accelerometer pair) whose normalised innovation squared exceeds
  its gate (chi-square 99.9 % of its dimension by default) is not fused (counted, flagged);
  dropouts are bodies not
  visible in a frame. A body gated out for ``gate_reset_s`` in a row is no outlier: the
  estimate is off (an unmodelled push outran the disturbance states, and the other bodies'
  poses hold it there); the first estimate's variances are added to its covariance's
  diagonal (the 26-state's and the disturbance's; the biases' and the cross-covariances
  stay) and the frame fused (counted, flagged).
- **Adaptive disturbance walk** (with the payload marker): while the motion capture's
  innovations run above ``disturbance_adapt_level`` (NIS per degree of freedom, frame mean)
  the disturbance's random walk grows, up to ``disturbance_random_walk_max``, and decays
  back when they are below: ``ln s += (level - target) dt / disturbance_adapt_time_s``, s >= 1
  scaling its variance. A steady model error leaves it at 1; a gust (whose force changes
  faster than the walk assumes) raises it. No mocap for ``mocap_timeout_s``: flagged, the estimate runs on the
  IMU and the model.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from flight import ekf_kernels as kernels
from flight.config import EstimatorSettings
from flight.design_memo import expm
from flight.linearize import DiscreteModel
from flight.model import N_X, QUAD_Q_OFFSET, PaperModel, pack_params
from messages.dialect import mavlink as mav
from messages.state import cable_angles, euler_zyx

N_BIAS = 6  # gyro biases; as many accelerometer biases
N_D = 13  # generalized-acceleration disturbances, one per coordinate (SI)
N_Z = kernels.N_Z
_B0, _A0, _D0, _M0 = kernels.B0, kernels.A0, kernels.D0, kernels.M0  # first gyro bias,
#   accelerometer bias, disturbance; the mass
PAYLOAD_POS = np.array([0, 2, 4])
# index of alpha_k and phi_k in x (paper order: coordinate i at 2 i, its rate at 2 i + 1)
_ALPHA, _EULER = kernels.ALPHA, kernels.EULER
assert N_Z == N_X + 2 * N_BIAS + N_D + 1 and _A0 == _B0 + N_BIAS and _D0 == _A0 + N_BIAS
assert _M0 == _D0 + N_D
assert kernels.N_X == N_X
assert _ALPHA == tuple(2 * o for o in QUAD_Q_OFFSET)
assert _EULER == tuple(2 * o + 4 for o in QUAD_Q_OFFSET)
# us: the longest a command may be sent before its time and still count (real time: the 5 Hz
# tick's command leads its time by at most one control period and the minimum lead)
COMMAND_AHEAD_US = 1_000_000
_FLAG_OF_BODY = (
    mav.TANDEM_ESTIMATOR_MOCAP_QUAD1,
    mav.TANDEM_ESTIMATOR_MOCAP_QUAD2,
    mav.TANDEM_ESTIMATOR_MOCAP_PAYLOAD,
)


@dataclass
class _Step:
    """One IMU instant: the command flown up to it, its IMU samples, the mocap captured there,
    and the posterior after them."""

    time_us: int
    u: np.ndarray  # (8,) rad/s over (previous step, time_us]
    gyro: np.ndarray | None  # (2, 3) rad/s body FLU, None when the sample is missing
    accel: np.ndarray | None  # (2, 3) m/s^2 body FLU, None when not fused at this step
    mocap: list = field(default_factory=list)  # [(body, measurement)]
    z: np.ndarray = field(default_factory=lambda: np.empty(0))  # (52,) posterior, once made
    P: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (52, 52)
    dqdd: np.ndarray | None = None  # (13, 26) d qdd / d x at the step's prior (accelerometer's H)


@dataclass(frozen=True)
class Estimate:
    """The estimate at ``time_us``: x (26,), its std (26,), gyro biases (6,) rad/s and
    accelerometer biases (6,) m/s^2 (body FLU, quad 1 then 2) with their std (6,) each,
    flags since the last :meth:`CableEkf.take_flags` and the largest mocap innovation ratio
    since then."""

    time_us: int
    x: np.ndarray
    std: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    flags: int
    innovation_ratio: float
    gyro_bias_std: np.ndarray
    accel_bias_std: np.ndarray


class CableEkf:
    """``add_command``, ``add_imu``, ``add_mocap`` as they arrive; ``advance_to(t_us)`` for the
    estimate at a sensor tick. ``dm``: the fc's linear model about trim (for the covariance);
    ``model``: the fc's nonlinear model; ``imu_period_us``: the IMU grid."""

    def __init__(
        self,
        settings: EstimatorSettings,
        model: PaperModel,
        dm: DiscreteModel,
        imu_period_us: int,
        cable_length_m: float,
    ):
        self.s = settings
        self.model = model
        self.length_m = cable_length_m
        self.imu_period_us = int(imu_period_us)
        h = self.imu_period_us * 1e-6
        self._u_trim = np.asarray(dm.trim.u, float)
        self._x_trim = np.asarray(dm.trim.x, float)
        # the linear model's one-step map with d as an input on the rate rows (exact ZOH)
        aug = np.zeros((N_X + N_D, N_X + N_D))
        aug[:N_X, :N_X] = dm.Ac
        aug[1:N_X:2, N_X:] = np.eye(N_D)
        phi = expm(aug * h)
        self._Bd = np.ascontiguousarray(phi[:N_X, N_X:])  # (26, 13): d held over one step
        F = np.eye(N_Z)
        F[:N_X, :N_X] = phi[:N_X, :N_X]
        F[:N_X, _D0:_M0] = self._Bd
        self._F = F
        # (Q, per-sample variances: gyro, accelerometer, white accelerations (13)) with the
        # payload marker seen at the start (True) and without it: chosen by _start
        self._tunings = {
            marker: (
                self._process_noise(h, marker),
                np.array(
                    [
                        settings.gyro_noise_density**2 / h,
                        settings.accelerometer_noise_density**2 / h,
                    ]
                    + [q * q / h for q in self._densities(marker)]
                ),
            )
            for marker in (True, False)
        }
        self._Q, self._noise = self._tunings[True]
        self._no_imu = np.zeros((2, 3))
        self._no_dqdd = np.zeros((N_D, N_X))
        self._params = pack_params(model.vehicle)
        self._H_payload = np.zeros((3, N_Z))
        self._H_payload[:, PAYLOAD_POS] = np.eye(3)
        sp, sa = settings.mocap_position_std_m, settings.mocap_attitude_std_rad
        self._R_quad = np.diag([sp * sp] * 3 + [sa * sa] * 3)
        self._R_payload = np.eye(3) * sp * sp
        self._history_steps = max(2, round(settings.history_s / h))
        self.rejected = 0  # mocap bodies failed the gate (count)
        self.accel_rejected = 0  # accelerometer pairs failed the gate (count, new steps only)
        self.late = 0  # mocap frames older than the history (count)
        self.resets = 0  # covariance resets after a body gated out for gate_reset_s (count)
        self.reset()

    def _densities(self, marker: bool) -> list[float]:
        """The white accelerations' densities per coordinate (13,), flight.model order, with
        the payload marker or without it (``*_no_marker``)."""
        s = self.s
        payload = s.accel_noise_payload if marker else s.accel_noise_payload_no_marker
        cable = s.accel_noise_cable if marker else s.accel_noise_cable_no_marker
        density = [payload] * 3
        for _ in range(2):
            density += [cable] * 2 + [s.accel_noise_attitude] * 3
        return density

    def _process_noise(self, h: float, marker: bool) -> np.ndarray:
        """Discrete white-acceleration noise per coordinate (position/rate pairs) and the
        biases', disturbance's and mass's random walks, (52, 52), with the marker or without it."""
        s = self.s
        walk = s.disturbance_random_walk if marker else s.disturbance_random_walk_no_marker
        Q = np.zeros((N_Z, N_Z))
        for i, q in enumerate(self._densities(marker)):
            q2 = q * q
            a, b = 2 * i, 2 * i + 1
            Q[a, a] = q2 * h**3 / 3
            Q[a, b] = Q[b, a] = q2 * h**2 / 2
            Q[b, b] = q2 * h
        Q[_B0:_A0, _B0:_A0] = np.eye(N_BIAS) * s.gyro_bias_random_walk**2 * h
        Q[_A0:_D0, _A0:_D0] = np.eye(N_BIAS) * s.accelerometer_bias_random_walk**2 * h
        Q[_D0:_M0, _D0:_M0] = np.eye(N_D) * walk**2 * h
        Q[_M0, _M0] = s.quad_mass_random_walk**2 * h
        return Q

    def reset(self) -> None:
        """Uninitialised: the next mocap frame with both quads visible starts the filter."""
        self._steps: deque[_Step] = deque()
        self._commands: list[tuple[int, np.ndarray]] = []
        self._imu: dict[int, np.ndarray] = {}  # time_us -> (2, 2, 3) gyro, accel: for its step
        self._imu_quads: dict[int, set] = {}
        self._flags = 0
        self._ratio = 0.0
        self._last_mocap_us: int | None = None
        self._pending_mocap: dict[int, list] = {}  # capture time_us -> bodies, ahead of the steps
        self._latest_frame: tuple | None = None  # (time_us, pos, q, visible) of the newest frame
        self._accel_aligned = False  # the accelerometer biases' first estimate not taken yet
        self._fuse_accel = True  # set at the start: with the marker only if configured
        self._gated_since: list[int | None] = [None] * 3  # capture us of each body's first
        #   rejection in a row (None: its last frame was fused)
        self._reset_var = np.zeros(N_Z)  # what a reset adds to P's diagonal: set at the start
        self._log_scale = 0.0  # ln of the disturbance walk's variance scale (adaptive, >= 0)
        self._log_scale_max = 0.0  # set at the start: with the marker only
        self._adapted_us: int | None = None  # the newest frame the scale has seen
        self._Q, self._noise = self._tunings[True]
        self._Q_base = self._Q

    def compile_kernels(self) -> None:
        """Compile (or load from numba's cache) the filter's kernels now, on scratch: a fresh
        environment takes seconds, better at start than at the first sensor tick."""
        z, P = np.zeros(N_Z), np.eye(N_Z)
        z[_M0] = self.model.vehicle.quad_mass
        step = _Step(self.imu_period_us, self._u_trim, self._no_imu, self._no_imu)
        self._run(z, P, [step])
        _, H = kernels.quad_pose_model(z, 0, self.length_m)
        kernels.gated_update(z, P, np.zeros(6), H, self._R_quad, 1.0, self._reset_var, True)

    def restart_from_latest(self) -> None:
        """Start afresh from the newest mocap frame alone (the vehicle parked, WAITING: how
        many parked frames arrived before the flight depends on the wall clock; starting
        from one keeps the flight bit-identical run to run)."""
        frame = self._latest_frame
        self.reset()
        if frame is not None:
            self.add_mocap(*frame)

    @property
    def initialized(self) -> bool:
        return bool(self._steps)

    # ------------------------------------------------------------------ inputs
    def add_command(self, time_us: int, u) -> None:
        """Rotor speeds (8,) rad/s commanded from ``time_us`` on, as the simulator holds them:
        a command replaces one for the same time and leaves the later ones (real time: the
        5 Hz tick's command is sent up to a period ahead, the inner loop's for earlier times
        after it); one more than ``COMMAND_AHEAD_US`` later is forgotten (the clock went back)."""
        u = np.asarray(u, float).copy()
        t = int(time_us)
        earlier = [c for c in self._commands if c[0] < t]
        later = [c for c in self._commands if t < c[0] <= t + COMMAND_AHEAD_US]
        self._commands = earlier + [(t, u)] + later
        if self._steps:  # keep what the history can still need
            oldest = self._steps[0].time_us
            keep = [c for c in self._commands if c[0] <= oldest]
            self._commands = keep[-1:] + [c for c in self._commands if c[0] > oldest]

    def _command_at(self, t_us: int) -> np.ndarray:
        """The command in effect over the IMU step ending at ``t_us`` (started before it)."""
        u = self._u_trim
        for start, v in self._commands:
            if start < t_us:
                u = v
            else:
                break
        return u

    def add_imu(self, time_us: int, quad: int, rates_flu, specific_force_flu) -> None:
        """One IMU sample of quad 0/1 at ``time_us`` (the IMU grid): gyro (3,) rad/s and
        accelerometer (3,) m/s^2, body FLU."""
        t = int(time_us)
        if self._steps and t <= self._steps[-1].time_us:
            return  # its step was already taken (a late sample): the model carried it
        sample = self._imu.get(t)
        if sample is None:
            sample = self._imu[t] = np.full((2, 2, 3), np.nan)
            self._imu_quads[t] = set()
        sample[0, quad] = rates_flu
        sample[1, quad] = specific_force_flu
        self._imu_quads[t].add(quad)

    def has_imu(self, time_us: int) -> bool:
        """True once both quads' IMU samples of ``time_us`` are in (or its step is taken)."""
        t = int(time_us)
        if self._steps and t <= self._steps[-1].time_us:
            return True
        return len(self._imu_quads.get(t, ())) == 2

    def add_mocap(self, time_us: int, pos, q_wxyz, visible) -> None:
        """One motion-capture frame captured at ``time_us``: pos (3, 3) m (quad 1, quad 2,
        payload), q (2, 4), visible (3,) bool. Fused at its capture time (rewinding the IMU
        steps since), or starts the filter."""
        pos = np.asarray(pos, float).reshape(3, 3)
        quats = np.asarray(q_wxyz, float).reshape(2, 4)
        self._latest_frame = (int(time_us), pos, quats, np.asarray(visible, bool))
        finite = np.isfinite(pos).all(axis=1).tolist()
        finite_q = np.isfinite(quats).all(axis=1).tolist() + [True]
        seen = [bool(visible[b]) and finite[b] and finite_q[b] for b in range(3)]
        if not self._steps:
            if seen[0] and seen[1]:
                self._start(int(time_us), pos, quats, seen[2])
            return
        if not any(seen):
            return
        eulers = euler_zyx(quats)  # both quads in one call (NaN for one not seen)
        bodies = [
            (b, pos[2].copy() if b == 2 else np.concatenate([pos[b], eulers[b]]))
            for b in range(3)
            if seen[b]
        ]
        t_us = int(time_us)
        steps = self._steps
        if t_us > steps[-1].time_us:  # captured after the newest step: fused when it is made
            self._pending_mocap.setdefault(t_us, []).extend(bodies)
            return
        if t_us < steps[0].time_us:
            self.late += 1
            return
        index = (t_us - steps[0].time_us) // self.imu_period_us
        step = steps[index]
        if index > 0 and step.mocap:  # run again with its own frames first
            self._run(steps[index - 1].z, steps[index - 1].P, [step])
        # the mocap comes last in a step: fused into its posterior, it gives what the step run
        # again with it would (the oldest step has no stored prior to run it from)
        step.z, step.P = self._fuse_mocap(step.z, step.P, bodies, t_us)
        step.mocap.extend(bodies)
        if index + 1 < len(steps):
            self._run(step.z, step.P, list(itertools.islice(steps, index + 1, None)))

    # -------------------------------------------------------------- the filter
    def _start(self, t_us: int, pos, quats, payload_seen: bool) -> None:
        """The first estimate from one frame: poses from the mocap, the payload from its
        marker (or hanging at the trim's cable angles below the quads), rates zero."""
        s = self.s
        x = self._x_trim.copy()
        x[1::2] = 0.0
        if payload_seen:
            payload = pos[2]
        else:
            rho = self.model.quad_positions(self._x_trim) - self._x_trim[PAYLOAD_POS]
            payload = np.mean(pos[:2] - rho, axis=0)
        x[PAYLOAD_POS] = payload
        alphas, betas = cable_angles(pos[:2], payload)
        eulers = euler_zyx(quats)
        for k in range(2):
            x[_ALPHA[k]], x[_ALPHA[k] + 2] = alphas[k], betas[k]
            x[_EULER[k] : _EULER[k] + 6 : 2] = eulers[k]
        z = np.concatenate([x, np.zeros(2 * N_BIAS + N_D), [self.model.vehicle.quad_mass]])
        var = np.empty(N_Z)
        var[0:6:2] = s.initial_position_std_m**2
        var[6:N_X:2] = s.initial_angle_std_rad**2
        var[1:N_X:2] = s.initial_rate_std**2
        var[_B0:_A0] = s.gyro_bias_initial_std**2
        var[_A0:_D0] = s.accelerometer_bias_initial_std**2
        # without the marker a disturbance on the payload and cables could hold a payload
        # offset no sensor sees, and the accelerometer has to outweigh the model's white
        # accelerations: the filter trusts its model more (docs/estimation.md)
        self._Q, self._noise = self._tunings[bool(payload_seen)]
        self._Q_base = self._Q
        walk, walk_max = s.disturbance_random_walk, s.disturbance_random_walk_max
        self._log_scale_max = 2.0 * math.log(max(walk_max / walk, 1.0)) if payload_seen else 0.0
        self._fuse_accel = s.accelerometer_with_marker or not payload_seen
        d_std = s.disturbance_initial_std if payload_seen else s.disturbance_initial_std_no_marker
        var[_D0:_M0] = d_std**2
        var[_M0] = s.quad_mass_initial_std**2
        self._reset_var = var.copy()
        self._reset_var[_B0:_D0] = 0.0  # the biases and the mass keep their covariance
        self._reset_var[_M0] = 0.0
        self._steps.append(_Step(t_us, self._u_trim, None, None, [], z, np.diag(var)))
        self._last_mocap_us = t_us

    def advance_to(self, t_us: int) -> Estimate | None:
        """Predict (and fuse the IMU samples) on the IMU grid up to ``t_us``; the estimate
        there (None before the first mocap frame)."""
        if not self._steps:
            return None
        new: list[_Step] = []
        t = self._steps[-1].time_us + self.imu_period_us
        while t <= t_us:
            imu = self._imu.pop(t, None)
            quads = self._imu_quads.pop(t, ())
            gyro = accel = None
            if imu is None or len(quads) < 2:
                self._flags |= mav.TANDEM_ESTIMATOR_IMU_GAP
            else:
                gyro = imu[0]
                if not self._accel_aligned:  # at the newest posterior: the steps before first
                    self._take(new)
                    new = []
                    self._align_accel_bias(np.ascontiguousarray(imu[1]), self._command_at(t))
                every = (t // self.imu_period_us) % self.s.accelerometer_every == 0
                if every and self._fuse_accel:
                    accel = np.ascontiguousarray(imu[1])
            new.append(_Step(t, self._command_at(t), gyro, accel, self._pending_mocap.pop(t, [])))
            t += self.imu_period_us
        self._take(new)
        last = self._steps[-1]
        while len(self._steps) > self._history_steps:
            self._steps.popleft()
        for old in [t for t in self._imu if t <= last.time_us]:
            self._imu.pop(old)
            self._imu_quads.pop(old, None)
        for old in [t for t in self._pending_mocap if t <= last.time_us]:
            self.late += 1  # off the IMU grid: never fused
            self._pending_mocap.pop(old)
        lost = self._last_mocap_us is None or (
            t_us - self._last_mocap_us > self.s.mocap_timeout_s * 1e6
        )
        if lost:
            self._flags |= mav.TANDEM_ESTIMATOR_MOCAP_LOST
        z, P = last.z, last.P
        std = np.sqrt(np.maximum(np.diag(P), 0.0))
        return Estimate(
            last.time_us,
            z[:N_X].copy(),
            std[:N_X].copy(),
            z[_B0:_A0].copy(),
            z[_A0:_D0].copy(),
            self._flags,
            self._ratio,
            std[_B0:_A0].copy(),
            std[_A0:_D0].copy(),
        )

    def _align_accel_bias(self, accel: np.ndarray, u: np.ndarray) -> None:
        """The accelerometer biases' first estimate: the first samples less the model's specific
        force at the newest posterior (the vehicle parked at trim when a flight starts), set in
        every stored posterior (no accelerometer fused before: as if the filter had started
        with it). Without it a turn-on bias (0.2 m/s^2) is first taken for a cable angle and
        the attitudes, the quads' poses then fail their gate and the filter runs away."""
        last = self._steps[-1]
        params = kernels.with_mass(self._params, last.z[_M0])
        pred, _ = kernels.accel_model(last.z, u, params, np.zeros((N_D, N_X)))
        delta = accel.reshape(6) - pred
        for s in self._steps:
            s.z = s.z.copy()
            s.z[_A0:_D0] += delta
        self._accel_aligned = True

    def take_flags(self) -> None:
        """Start collecting flags and the innovation ratio afresh (after a publication)."""
        self._flags, self._ratio = 0, 0.0

    @property
    def mocap_lost(self) -> bool:
        return bool(self._flags & mav.TANDEM_ESTIMATOR_MOCAP_LOST)

    def _take(self, steps: list[_Step]) -> None:
        """Run new steps after the newest and keep them; count the accelerometers' rejections."""
        if not steps:
            return
        last = self._steps[-1]
        for nis in self._run(last.z, last.P, steps):
            if nis > self.s.gate_accelerometer:
                self.accel_rejected += 1
                self._flags |= mav.TANDEM_ESTIMATOR_REJECTED
        self._steps.extend(steps)

    def _run(self, z, P, steps: list[_Step]) -> list[float]:
        """Prior -> posterior over consecutive IMU steps from the posterior (z, P) before the
        first: predict, gyro, accelerometer (one kernel call for a run of steps), then the
        mocap captured at a step; each step's posterior set. The accelerometers' NIS per step
        (-1 where not fused)."""
        out: list[float] = []
        start = 0
        while start < len(steps):
            end = start
            while end < len(steps) - 1 and not steps[end].mocap:
                end += 1
            batch = steps[start : end + 1]
            known = np.array([s.dqdd is not None for s in batch])
            dqdd = np.stack([self._no_dqdd if s.dqdd is None else s.dqdd for s in batch])
            zs, Ps, nis = kernels.imu_steps(
                z, P, np.stack([s.u for s in batch]),
                np.stack([self._no_imu if s.gyro is None else s.gyro for s in batch]),
                np.array([s.gyro is not None for s in batch]),
                np.stack([self._no_imu if s.accel is None else s.accel for s in batch]),
                np.array([s.accel is not None for s in batch]), dqdd, known, self._F,
                self._Bd, self._Q, self._noise, self.s.gate_accelerometer,
                self.imu_period_us * 1e-6, self._params,
            )  # fmt: skip
            for i, s in enumerate(batch):
                s.z, s.P = zs[i], Ps[i]
                s.dqdd = dqdd[i] if s.accel is not None else self._no_dqdd
            last = batch[-1]
            if last.mocap:
                last.z, last.P = self._fuse_mocap(last.z, last.P, last.mocap, last.time_us)
            z, P = last.z, last.P
            out.extend(nis.tolist())
            start = end + 1
        return out

    @property
    def quad_mass_kg(self) -> float:
        """The quads' mass the filter's model flies with now (kg; NaN before the start)."""
        return float(self._steps[-1].z[_M0]) if self._steps else math.nan

    @property
    def disturbance_scale(self) -> float:
        """The disturbance walk's variance scale now (1: as configured)."""
        return math.exp(self._log_scale)

    def _adapt(self, t_us: int, level: float) -> None:
        """The disturbance walk's scale after a frame captured at ``t_us`` whose bodies'
        mean NIS per dof is ``level`` (each frame once, in capture order)."""
        last = self._adapted_us
        self._adapted_us = t_us
        if last is None or t_us <= last or self._log_scale_max == 0.0:
            return
        dt = min(t_us - last, 100_000) * 1e-6
        excess = min(level, 100.0) - self.s.disturbance_adapt_level
        log_scale = self._log_scale + excess * dt / self.s.disturbance_adapt_time_s
        log_scale = min(max(log_scale, 0.0), self._log_scale_max)
        if log_scale != self._log_scale:
            self._log_scale = log_scale
            self._Q = self._Q_base.copy()
            self._Q[_D0:_M0, _D0:_M0] *= math.exp(log_scale)

    def _fuse_mocap(self, z, P, bodies, t_us: int):
        levels = []
        for body, meas in bodies:
            if body == 2:
                H = self._H_payload
                y = meas - z[PAYLOAD_POS]
                R, gate = self._R_payload, self.s.gate_payload
            else:
                pred, H = kernels.quad_pose_model(z, body, self.length_m)
                y = meas - pred
                y[3:] = (y[3:] + math.pi) % (2 * math.pi) - math.pi
                R, gate = self._R_quad, self.s.gate_quad
            since = self._gated_since[body]
            reset_us = self.s.gate_reset_s * 1e6  # gated out this long in a row: reset
            may_reset = since is not None and since <= t_us and t_us - since >= reset_us
            z, P, nis, outcome = kernels.gated_update(
                z, P, y, H, R, gate, self._reset_var, may_reset
            )
            levels.append(nis / len(y))
            self._ratio = max(self._ratio, nis / gate)
            if outcome != 0:
                self.rejected += 1
                self._flags |= mav.TANDEM_ESTIMATOR_REJECTED
            if outcome == 1:
                if since is None or t_us < since:
                    self._gated_since[body] = t_us
                continue
            if outcome == 2:  # gated out too long: the estimate is off
                self.resets += 1
                self._flags |= mav.TANDEM_ESTIMATOR_RESET
            self._gated_since[body] = None
            self._flags |= _FLAG_OF_BODY[body]
            if self._last_mocap_us is None or t_us > self._last_mocap_us:
                self._last_mocap_us = t_us
        if levels and (self._adapted_us is None or t_us > self._adapted_us):
            self._adapt(t_us, sum(levels) / len(levels))
        return z, P
