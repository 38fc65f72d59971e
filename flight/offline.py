"""Offline closed loop: a controller (MPC or LQR) flies the paper model, no bus.

The plant is :class:`flight.model.PaperModel` integrated by RK4 at ``step_s`` (1 ms);
each tick (``dt_s``) the controller sees the exact state and its rotor speeds are held
until the next tick. The flight stops at divergence (docs/architecture.md): a quad tilt
(angle of body z from world z) above 80 deg, a cable |beta| above 85 deg, or a
non-finite state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.horizon import ReferenceSource, reference_horizon
from flight.lqr import LqrController
from flight.model import X_INDEX, X_PAYLOAD_POS, PaperModel
from flight.mpc import ControlResult, MpcController

TILT_MAX_RAD = math.radians(80.0)
BETA_ABS_MAX_RAD = math.radians(85.0)
DIVERGENCE_REASONS = ("non-finite state", "tilt > 80 deg", "|beta| > 85 deg")

# Paper state indices: cable angles (alpha1, beta1, alpha2, beta2), Euler angles per quad.
CABLE_ANGLES = np.array([X_INDEX[n] for n in ("alpha1", "beta1", "alpha2", "beta2")])
EULER = np.array([[X_INDEX[f"{a}{k}"] for a in ("phi", "theta", "psi")] for k in (1, 2)])


@dataclass(frozen=True)
class FlightLog:
    """A flown closed loop, truncated at divergence.

    Per plant step (K samples, t = 0, step_s, ...): ``t_s`` (K,), ``states`` (K, 26).
    Per controller tick (T ticks): ``tick_t_s`` (T,), ``tick_states`` (T, 26) seen by the
    controller, ``inputs`` (T, 8) applied rad/s, ``references`` (T, 26) reference at the
    tick, ``results`` the MPC's ControlResults (empty for LQR).
    """

    t_s: np.ndarray
    states: np.ndarray
    tick_t_s: np.ndarray
    tick_states: np.ndarray
    inputs: np.ndarray
    references: np.ndarray
    results: tuple[ControlResult, ...]
    diverged_at_s: float | None
    divergence_reason: str | None

    @property
    def payload_position(self) -> np.ndarray:
        """(K, 3) payload position, m, world frame."""
        return self.states[:, X_PAYLOAD_POS]

    @property
    def cable_angles(self) -> np.ndarray:
        """(K, 4) [alpha1, beta1, alpha2, beta2], rad."""
        return self.states[:, CABLE_ANGLES]

    @property
    def euler(self) -> np.ndarray:
        """(K, 2, 3) ZYX Euler angles [phi, theta, psi] per quad, rad."""
        return self.states[:, EULER]

    @property
    def tilt(self) -> np.ndarray:
        """(K, 2) angle between each quad's body z and world z, rad."""
        return quad_tilt(self.states)


def quad_tilt(states: np.ndarray) -> np.ndarray:
    """(..., 2) tilt of both quads, rad: arccos(cos phi cos theta) for ZYX Euler angles."""
    e = states[..., EULER]
    return np.arccos(np.clip(np.cos(e[..., 0]) * np.cos(e[..., 1]), -1.0, 1.0))


def divergence(states: np.ndarray) -> tuple[int, str] | None:
    """First diverged sample of ``states`` (K, 26) and why, or None."""
    bad_finite = ~np.all(np.isfinite(states), axis=1)
    with np.errstate(invalid="ignore"):
        bad_tilt = np.any(quad_tilt(states) > TILT_MAX_RAD, axis=1)
        bad_beta = np.any(np.abs(states[:, CABLE_ANGLES[[1, 3]]]) > BETA_ABS_MAX_RAD, axis=1)
    bad = np.stack([bad_finite, bad_tilt, bad_beta])  # (3, K)
    if not bad.any():
        return None
    first = int(np.argmax(bad.any(axis=0)))
    return first, DIVERGENCE_REASONS[int(np.argmax(bad[:, first]))]


def fly(
    plant: PaperModel,
    controller: MpcController | LqrController,
    x0: np.ndarray,
    sample: ReferenceSource,
    duration_s: float,
    dt_s: float,
    trim_x: np.ndarray,
    u0: np.ndarray,
    step_s: float = 1e-3,
) -> FlightLog:
    """Fly ``controller`` from ``x0`` (26,) along ``sample`` for ``duration_s``.

    ``u0`` (8,) rad/s is the rotor speed applied before the first tick (the MPC's first
    per-tick change bound starts from it); ``trim_x`` (26,) fills the reference's
    non-payload states.
    """
    steps_per_tick = round(dt_s / step_s)
    if abs(steps_per_tick * step_s - dt_s) > 1e-9 * dt_s:
        raise ValueError(f"dt_s={dt_s} is not a whole number of plant steps {step_s}")
    n_ticks = math.ceil(duration_s / dt_s - 1e-9)
    is_mpc = isinstance(controller, MpcController)
    horizon = controller.horizon if is_mpc else 0

    x = np.asarray(x0, float).copy()
    u_prev = np.asarray(u0, float).copy()
    fine = [x[None, :]]
    ticks, tick_states, inputs, refs, results = [], [], [], [], []
    diverged_at, reason = None, None
    for k in range(n_ticks):
        t = k * dt_s
        x_ref = reference_horizon(sample, t, horizon, dt_s, trim_x)
        if is_mpc:
            result = controller.solve(x, x_ref, u_prev)
            results.append(result)
            u = result.u
        else:
            u = controller.control(x, x_ref[0])
        ticks.append(t)
        tick_states.append(x.copy())
        inputs.append(np.array(u, float))
        refs.append(x_ref[0])
        block = np.empty((steps_per_tick, x.size))
        for i in range(steps_per_tick):
            x = plant.rk4_step(x, u, step_s)
            block[i] = x
        found = divergence(block)
        if found is not None:
            i, reason = found
            fine.append(block[: i + 1])
            diverged_at = t + (i + 1) * step_s
            break
        fine.append(block)
        u_prev = np.array(u, float)
    states = np.concatenate(fine)
    return FlightLog(
        t_s=np.arange(len(states)) * step_s,
        states=states,
        tick_t_s=np.array(ticks),
        tick_states=np.array(tick_states),
        inputs=np.array(inputs),
        references=np.array(refs),
        results=tuple(results),
        diverged_at_s=diverged_at,
        divergence_reason=reason,
    )
