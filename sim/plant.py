"""The truth plant: two rigid quads, a point-mass payload, two unilateral cables (no I/O).

Wraps the numba kernels of :mod:`sim.dynamics`: rotor commands are held between calls,
``advance`` runs a whole number of fixed RK4 steps inside numba and stops (for good) at
the first divergence. World frame z up, SI units, quaternions scalar-first body->world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim import dynamics
from sim import layout as L
from sim.disturbances import Gusts, StateNoise
from sim.divergence import limits, reason
from sim.trim import trim_pose

LENGTH_TOL_M = 1e-9  # set_state: a cable this close to its length starts taut


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the plant; world frame z up, SI."""

    time_s: float
    quad_pos: np.ndarray  # (2,3) m
    quad_vel: np.ndarray  # (2,3) m/s
    quad_q: np.ndarray  # (2,4) wxyz body->world
    quad_rates: np.ndarray  # (2,3) rad/s, body frame
    payload_pos: np.ndarray  # (3,) m
    payload_vel: np.ndarray  # (3,) m/s
    cable_tension: np.ndarray  # (2,) N
    cable_taut: np.ndarray  # (2,) bool
    rotor_speed: np.ndarray  # (8,) rad/s, actual (after motor lag)
    quad_acc: np.ndarray  # (2,3) m/s^2, world frame: the quads' accelerations (gravity in)


@dataclass(frozen=True)
class StateSamples:
    """The plant state at instants of a grid inside an advance (:meth:`Plant.advance_recorded`),
    row j at ``time_s[j]`` = ``index[j] / rate_hz``; world frame z up, SI."""

    index: np.ndarray  # (K,) int, the instants' indices on the grid from t = 0
    time_s: np.ndarray  # (K,) s
    quad_pos: np.ndarray  # (K, 2, 3) m
    quad_vel: np.ndarray  # (K, 2, 3) m/s
    quad_acc: np.ndarray  # (K, 2, 3) m/s^2, world frame (gravity in: -g e_z at free fall)
    quad_q: np.ndarray  # (K, 2, 4) wxyz body (FLU) -> world
    quad_rates: np.ndarray  # (K, 2, 3) rad/s, body frame (FLU)
    payload_pos: np.ndarray  # (K, 3) m
    payload_vel: np.ndarray  # (K, 3) m/s
    cable_tension: np.ndarray  # (K, 2) N
    cable_taut: np.ndarray  # (K, 2) bool
    rotor_speed: np.ndarray  # (K, 8) rad/s

    def __len__(self) -> int:
        return len(self.time_s)

    def state(self, j: int) -> PlantState:
        """Row ``j`` as a full PlantState."""
        return PlantState(
            time_s=float(self.time_s[j]),
            quad_pos=self.quad_pos[j].copy(),
            quad_vel=self.quad_vel[j].copy(),
            quad_q=self.quad_q[j].copy(),
            quad_rates=self.quad_rates[j].copy(),
            payload_pos=self.payload_pos[j].copy(),
            payload_vel=self.payload_vel[j].copy(),
            cable_tension=self.cable_tension[j].copy(),
            cable_taut=self.cable_taut[j].copy(),
            rotor_speed=self.rotor_speed[j].copy(),
            quad_acc=self.quad_acc[j].copy(),
        )


@dataclass(frozen=True)
class TruthSamples:
    """Truth at a fixed period inside an advance (the end of each sub-interval); world z up."""

    time_s: np.ndarray  # (K,) s
    payload_pos: np.ndarray  # (K, 3) m
    quad_pos: np.ndarray  # (K, 2, 3) m


@dataclass(frozen=True)
class _Schedule:
    """What :meth:`Plant.advance_recorded` records in one call (relative to its first step):
    record r at ``at_frac[r]`` of step ``at_step[r]``; the grid instants' indices (relative to
    the call's base) and their records, the truth samples' records."""

    at_step: np.ndarray  # (R,) int64, non-decreasing
    at_frac: np.ndarray  # (R,) in (0, 1]
    index: np.ndarray  # (M,) int64
    sensor_rows: np.ndarray  # (M,) int64, records of the grid instants
    truth_rows: np.ndarray  # (T,) int64, records of the truth samples
    sensor_all: bool  # sensor_rows is every record, in order


@dataclass(frozen=True)
class Divergence:
    """Why and when a run ended: e.g. "tilt of quad 1 reached 80.3 deg"."""

    time_s: float
    reason: str


# each quad's entries of one kind lie side by side in the state vector (sim.layout)
assert all(s[1] == s[0] + w for s, w in ((L.POS, 3), (L.VEL, 3), (L.QUAT, 4), (L.RATE, 3)))


def _quads(x: np.ndarray, starts: tuple, width: int) -> np.ndarray:
    """Both quads' ``width`` entries from ``starts`` of the state ``x``, (2, width), a copy."""
    return x[starts[0] : starts[0] + 2 * width].reshape(2, width).copy()


class Plant:
    """The simulator's physics; ``Plant(load_vehicle(), load_sim_config())``.

    The integrated vehicle is ``params`` = vehicle.toml scaled by sim.toml's [plant]
    factors (sim.config.PlantConfig); ``vehicle`` stays the unscaled VehicleParams.
    """

    def __init__(self, vehicle, sim_config):
        self.vehicle = vehicle
        self.config = sim_config
        self.params = sim_config.plant.parameters(vehicle)
        self._rate_hz = sim_config.physics.physics_rate_hz
        self._h = 1.0 / self._rate_hz
        self._p = dynamics.parameters(self.params, sim_config.physics)
        self._limits = limits(sim_config.divergence)
        self.trim = trim_pose(self.params, sim_config.initial)
        # All eight are equal for the nominal plant's symmetric default pose (449.01 rad/s).
        self.trim_rotor_speeds: np.ndarray = self.trim.rotor_speed.copy()
        self.hover_rotor_speed: float = float(np.mean(self.trim.rotor_speed))
        self._gusts = Gusts(sim_config.disturbances, self._h)
        self._noise = StateNoise(sim_config.disturbances)
        self._wk = np.zeros((5, L.NX))
        self._lam = np.zeros(2)
        self._xs = np.zeros(L.NX)
        self._xb = np.zeros(L.NX)
        # advance_recorded: the partial steps' own scratch, and its schedules per phase
        self._record_scratch = (
            np.empty(L.NX), np.empty(2, dtype=np.bool_), np.empty((5, L.NX)), np.empty(2),
            np.empty(L.NX), np.empty(L.NX),
        )  # fmt: skip
        self._schedules: dict[tuple[int, int, int, int], _Schedule] = {}
        self.reset()

    @property
    def step_s(self) -> float:
        """The physics step, s."""
        return self._h

    def reset(self) -> None:
        """Back to the configured trim pose at rest, rotors at trim, seeds restarted."""
        t = self.trim
        x = np.zeros(L.NX)
        for k in range(2):
            x[L.POS[k] : L.POS[k] + 3] = t.quad_pos[k]
            x[L.QUAT[k] : L.QUAT[k] + 4] = t.quad_q[k]
        x[L.POS[2] : L.POS[2] + 3] = t.payload_pos
        x[L.ROTOR :] = t.rotor_speed
        self._x = x
        self._cmd = t.rotor_speed.copy()
        self._taut = np.ones(2, dtype=np.bool_)
        self._steps = 0
        self.diverged: Divergence | None = None
        self._gusts.reset()
        self._noise.reset()

    def set_state(self, state: PlantState) -> None:
        """Start from ``state`` (cable_tension/cable_taut are recomputed from the geometry).

        Cables within LENGTH_TOL_M of their length start taut; rotor commands are set to
        ``state.rotor_speed``. Raises ValueError for a cable longer than its length.
        """
        x = np.zeros(L.NX)
        for k in range(2):
            x[L.POS[k] : L.POS[k] + 3] = state.quad_pos[k]
            x[L.VEL[k] : L.VEL[k] + 3] = state.quad_vel[k]
            q = np.asarray(state.quad_q[k], dtype=float)
            x[L.QUAT[k] : L.QUAT[k] + 4] = q / np.linalg.norm(q)
            x[L.RATE[k] : L.RATE[k] + 3] = state.quad_rates[k]
        x[L.POS[2] : L.POS[2] + 3] = state.payload_pos
        x[L.VEL[2] : L.VEL[2] + 3] = state.payload_vel
        gaps = np.linalg.norm(state.quad_pos - state.payload_pos, axis=1)
        gaps -= self.params.cable_length
        if np.any(gaps > LENGTH_TOL_M):
            raise ValueError(f"cable longer than its length by {gaps.max():.3g} m")
        self._x = x
        self._taut = gaps >= -LENGTH_TOL_M
        self._steps = round(state.time_s * self._rate_hz)
        self.diverged = None
        self.set_rotor_speeds(state.rotor_speed)
        self._x[L.ROTOR :] = self._cmd

    def set_rotor_speeds(self, omega: np.ndarray) -> None:
        """Command (8,) rad/s, held until the next call; clipped to the vehicle's range."""
        omega = np.asarray(omega, dtype=float)
        if omega.shape != (8,):
            raise ValueError(f"rotor speeds must have shape (8,), got {omega.shape}")
        if not np.all(np.isfinite(omega)):
            raise ValueError("non-finite rotor speed command")
        self._cmd = np.clip(omega, self.params.rotor_speed_min, self.params.rotor_speed_max)
        if self.config.physics.motor_time_constant_s == 0.0:
            self._x[L.ROTOR :] = self._cmd

    def compile_kernels(self, recorded: bool = False) -> None:
        """Compile the numba physics kernels now (one physics step on scratch copies; the
        state, the gust stream and the step count are untouched). A fresh environment has no
        kernel cache and compiles for several seconds: done before the first state goes out,
        the first armed slice of a real-time flight does not stall for it. ``recorded``: also
        the kernel of :meth:`advance_recorded` (the sensors')."""
        dynamics.run(
            self._x.copy(), self._cmd.copy(), self._p, np.zeros((1, L.NE)), self._taut.copy(),
            self._h, 1, self._limits, self._wk.copy(), self._lam.copy(), self._xs.copy(),
            self._xb.copy(),
        )  # fmt: skip
        if recorded:
            self._run_recorded(
                self._x.copy(), self._taut.copy(), np.zeros((1, L.NE)), 1,
                np.array([0, 0]), np.array([0.5, 1.0]),
            )  # fmt: skip

    def _run_recorded(self, x, taut, ext, n, at_step, at_frac):
        """:func:`sim.dynamics.run_recorded` on ``x``, ``taut`` (in place) with fresh output
        arrays: (steps taken, records, code, value, states, derivatives, lam, taut flags)."""
        k = len(at_step)
        out_x, out_dx = np.empty((k, L.NX)), np.empty((k, L.NX))
        out_lam, out_taut = np.empty((k, 2)), np.empty((k, 2), dtype=np.bool_)
        taken, recorded, code, value = dynamics.run_recorded(
            x, self._cmd, self._p, ext, taut, self._h, n, self._limits,
            self._wk, self._lam, self._xs, self._xb,
            at_step, at_frac, out_x, out_dx, out_lam, out_taut, *self._record_scratch,
        )  # fmt: skip
        return taken, recorded, code, value, out_x, out_dx, out_lam, out_taut

    def advance(self, duration_s: float) -> Divergence | None:
        """Integrate ``duration_s`` (a whole number of physics steps); stops at divergence."""
        if self.diverged is not None:
            return self.diverged
        return self._run(self._whole_steps(duration_s))

    def _whole_steps(self, duration_s: float) -> int:
        """The number of physics steps in ``duration_s`` (ValueError if not whole)."""
        steps_float = duration_s * self._rate_hz
        n = round(steps_float)
        if n < 0 or abs(n - steps_float) > 1e-6:
            raise ValueError(
                f"advance({duration_s}) is not a whole number of {self._h} s physics steps"
            )
        return n

    def _run(self, n: int) -> Divergence | None:
        """``n`` physics steps (the gusts drawn for them); stops at divergence."""
        ext = self._gusts.forces(n)
        taken, code, value = dynamics.run(
            self._x, self._cmd, self._p, ext, self._taut, self._h, n, self._limits,
            self._wk, self._lam, self._xs, self._xb,
        )  # fmt: skip
        self._steps += taken
        if code != 0:
            self.diverged = Divergence(self._steps * self._h, reason(code, value))
        return self.diverged

    def advance_sampled(
        self, duration_s: float, sample_period_s: float
    ) -> tuple[Divergence | None, TruthSamples]:
        """``advance(duration_s)``, sampling the truth at every whole multiple of
        ``sample_period_s`` (a whole number of physics steps) of sim time the interval reaches
        (none when it is shorter and crosses none); stops at divergence (the samples end
        there). The physics is the same as one advance: the steps and the gust stream do not
        depend on the split."""
        end = self._steps + self._whole_steps(duration_s)
        every = self._whole_steps(sample_period_s)
        if every < 1:
            raise ValueError(f"sample period {sample_period_s} s is shorter than a physics step")
        n = end // every - self._steps // every
        times, payload, quads = np.empty(n), np.empty((n, 3)), np.empty((n, 2, 3))
        x, taken = self._x, 0
        while self._steps < end and self.diverged is None:
            chunk = min(every - self._steps % every, end - self._steps)
            if self._run(chunk) is not None or self._steps % every:
                continue
            times[taken] = self._steps * self._h
            payload[taken] = x[L.POS[2] : L.POS[2] + 3]
            quads[taken] = _quads(x, L.POS, 3)
            taken += 1
        return self.diverged, TruthSamples(times[:taken], payload[:taken], quads[:taken])

    def advance_recorded(
        self, duration_s: float, rate_hz: int, truth_period_s: float | None = None
    ) -> tuple[Divergence | None, StateSamples, TruthSamples | None]:
        """``advance(duration_s)``, recording the full state at every instant j / ``rate_hz``
        (j integer: the absolute grid from t = 0, e.g. the IMU's) the interval (t, t +
        duration] reaches, and (``truth_period_s``) the truth samples of
        :meth:`advance_sampled` (the same grid and the same values). An instant between two
        physics steps is the state a partial physics step from the step before would reach,
        computed on a copy: the physics itself, its steps and the gust stream, is exactly
        ``advance``'s, whatever the split. Stops at divergence (the records end there)."""
        n = self._whole_steps(duration_s)
        rate = int(rate_hz)
        if rate < 1 or rate != rate_hz:
            raise ValueError(f"record rate {rate_hz} Hz must be a whole number of Hz >= 1")
        every = 0
        if truth_period_s is not None:
            every = self._whole_steps(truth_period_s)
            if every < 1:
                raise ValueError(f"sample period {truth_period_s} s is shorter than a physics step")
        s0 = self._steps
        if self.diverged is not None:
            n = 0
        plan = self._schedule(s0, n, rate, every)
        ext = self._gusts.forces(n)
        taken, recorded, code, value, xr, dxr, lamr, tautr = self._run_recorded(
            self._x, self._taut, ext, n, plan.at_step, plan.at_frac
        )
        self._steps += taken
        if code != 0:
            self.diverged = Divergence(self._steps * self._h, reason(code, value))
        rows = plan.sensor_rows
        if recorded < len(plan.at_step):
            rows = rows[rows < recorded]
            x, dx, lam, taut = xr[rows], dxr[rows], lamr[rows], tautr[rows]
        elif plan.sensor_all:  # every record is a grid instant's, in order
            x, dx, lam, taut = xr, dxr, lamr, tautr
        else:
            x, dx, lam, taut = xr[rows], dxr[rows], lamr[rows], tautr[rows]
        quads = x[:, L.POS[0] : L.POS[0] + 6].reshape(-1, 2, 3)
        payload = x[:, L.POS[2] : L.POS[2] + 3]
        index = plan.index[: len(rows)] + (s0 * rate) // self._rate_hz
        samples = StateSamples(
            index=index,
            time_s=index / rate,
            quad_pos=quads,
            quad_vel=x[:, L.VEL[0] : L.VEL[0] + 6].reshape(-1, 2, 3),
            quad_acc=dx[:, L.VEL[0] : L.VEL[0] + 6].reshape(-1, 2, 3),
            quad_q=x[:, L.QUAT[0] : L.QUAT[0] + 8].reshape(-1, 2, 4),
            quad_rates=x[:, L.RATE[0] : L.RATE[0] + 6].reshape(-1, 2, 3),
            payload_pos=payload,
            payload_vel=x[:, L.VEL[2] : L.VEL[2] + 3],
            cable_tension=lam * np.sqrt(np.sum((quads - payload[:, None, :]) ** 2, axis=2)),
            cable_taut=taut & (lam > 0.0),
            rotor_speed=x[:, L.ROTOR :],
        )
        truth = None
        if every:
            t_rows = plan.truth_rows
            if recorded < len(plan.at_step):
                t_rows = t_rows[t_rows < recorded]
            xt = xr[t_rows]
            truth = TruthSamples(
                (s0 + plan.at_step[t_rows] + 1) * self._h,
                xt[:, L.POS[2] : L.POS[2] + 3],
                xt[:, L.POS[0] : L.POS[0] + 6].reshape(-1, 2, 3),
            )
        return self.diverged, samples, truth

    def _schedule(self, s0: int, n: int, rate: int, every: int) -> _Schedule:
        """The instants :meth:`advance_recorded` records in the steps (s0, s0 + n]: the grid
        j / ``rate`` and the truth's every ``every`` steps (0: none). The pattern repeats every
        lcm(physics rate / gcd(physics rate, rate), every) steps: kept per phase."""
        phys = self._rate_hz
        cycle = phys // math.gcd(phys, rate)
        if every:
            cycle = math.lcm(cycle, every)
        key = (n, rate, every, s0 % cycle)
        plan = self._schedules.get(key)
        if plan is not None:
            return plan
        base = (s0 * rate) // phys
        index = np.arange(base + 1, ((s0 + n) * rate) // phys + 1, dtype=np.int64)
        whole, rem = np.divmod(index * phys, rate)
        on_grid = rem == 0
        at_step = np.where(on_grid, whole - 1, whole) - s0
        at_frac = np.where(on_grid, 1.0, rem / rate)
        truth_steps = np.empty(0, dtype=np.int64)
        if every:
            truth_steps = np.arange((s0 // every + 1) * every, s0 + n + 1, every, dtype=np.int64)
        # one record per distinct instant (a truth instant can be a grid instant too); sorted
        keys = np.concatenate([at_step + at_frac, (truth_steps - s0 - 1) + 1.0])
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        m = len(index)
        plan = _Schedule(
            at_step=np.concatenate([at_step, truth_steps - s0 - 1])[first].astype(np.int64),
            at_frac=np.concatenate([at_frac, np.ones(len(truth_steps))])[first],
            index=index - base,
            sensor_rows=inverse[:m].astype(np.int64),
            truth_rows=inverse[m:].astype(np.int64),
            sensor_all=bool(np.array_equal(inverse[:m], np.arange(len(first)))),
        )
        if len(self._schedules) < 64:
            self._schedules[key] = plan
        return plan

    @property
    def time_s(self) -> float:
        """Sim time now, s (``state().time_s`` without building the state)."""
        return self._steps * self._h

    def state(self) -> PlantState:
        """The true state now; tensions from the constraint solve at this state."""
        x = self._x
        dynamics.derivative(
            x, self._cmd, self._p, self._gusts.current(), self._taut, self._wk[0], self._lam
        )
        quad = _quads(x, L.POS, 3)
        payload = x[L.POS[2] : L.POS[2] + 3].copy()
        tension = self._lam * np.linalg.norm(quad - payload, axis=1)
        return PlantState(
            time_s=self._steps * self._h,
            quad_pos=quad,
            quad_vel=_quads(x, L.VEL, 3),
            quad_q=_quads(x, L.QUAT, 4),
            quad_rates=_quads(x, L.RATE, 3),
            payload_pos=payload,
            payload_vel=x[L.VEL[2] : L.VEL[2] + 3].copy(),
            cable_tension=tension,
            cable_taut=self._taut & (self._lam > 0.0),
            rotor_speed=x[L.ROTOR :].copy(),
            quad_acc=_quads(self._wk[0], L.VEL, 3),
        )

    def published_state(self) -> PlantState:
        """The state with the configured noise (== state() when noise is off)."""
        s = self.state()
        return self._noise.perturb(s) if self._noise.enabled else s

    def energy(self) -> float:
        """Kinetic (translation + rotation) plus potential energy, J (zero at z = 0)."""
        v, x = self.params, self._x
        inertia = np.array(v.inertia)
        masses = (*v.quad_mass, v.payload_mass)
        e = 0.0
        for body in range(3):
            vel = x[L.VEL[body] : L.VEL[body] + 3]
            e += masses[body] * (0.5 * vel @ vel + v.gravity * x[L.POS[body] + 2])
        for k in range(2):
            w = x[L.RATE[k] : L.RATE[k] + 3]
            e += 0.5 * w @ (inertia * w)
        return float(e)

    def momentum(self) -> np.ndarray:
        """Total linear momentum (3,), kg m/s."""
        v, x = self.params, self._x
        return (
            v.quad_mass[0] * x[L.VEL[0] : L.VEL[0] + 3]
            + v.quad_mass[1] * x[L.VEL[1] : L.VEL[1] + 3]
            + v.payload_mass * x[L.VEL[2] : L.VEL[2] + 3]
        )
