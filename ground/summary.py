"""The end of a flight and its summary: the one rule and the one summary of ``fly --json``,
``report`` and ``compare``.

:class:`FlightWindow` decides which controller ticks belong to the flight and when it ended;
:func:`flight_summary` joins each tick with the simulator state of the same ``time_usec`` and
computes the metrics (:func:`summarize`). Live flights feed both from the bus
(:mod:`ground.flight`), recordings from the rows read back (:mod:`ground.report`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from common.bounds import StateBounds
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays, cable_angles


@dataclass(frozen=True)
class TickRow:
    """What the summary needs of one TANDEM_CONTROLLER_STATUS (field names as on the wire)."""

    time_usec: int  # sim time of the state the tick answered
    mode: int  # TANDEM_MODE
    controller: int  # TANDEM_CONTROLLER
    qp_status: int  # TANDEM_QP_STATUS
    ref_pos: np.ndarray  # (3,) m
    solve_time: float  # s
    latency: float  # s, wall
    missed_deadlines: int

    @classmethod
    def of(cls, msg) -> TickRow:
        """The row of a decoded TANDEM_CONTROLLER_STATUS message."""
        return cls(
            time_usec=int(msg.time_usec),
            mode=int(msg.mode),
            controller=int(msg.controller),
            qp_status=int(msg.qp_status),
            ref_pos=np.asarray(msg.ref_pos, float),
            solve_time=float(msg.solve_time),
            latency=float(msg.latency),
            missed_deadlines=int(msg.missed_deadlines),
        )


LISTEN_AFTER_END_S = 0.2  # wall time a flight's late ticks are still taken after its end


class FlightWindow:
    """The end-of-flight rule. Fed states and ticks in arrival order: the flight is the
    ticks in MISSION mode; it ends at the first tick in another mode after the first MISSION
    tick, or at the first diverged state. MISSION ticks that still arrive after the end (the
    caller decides how long it listens) belong to the flight."""

    def __init__(self):
        self.ticks: list[TickRow] = []
        self.diverged_us: int | None = None
        self.ended = False

    def on_state(self, time_usec: int, sim_status: int) -> bool:
        """A simulator state; True when it ends the flight (the first diverged one)."""
        if sim_status == mav.TANDEM_SIM_STATUS_DIVERGED and self.diverged_us is None:
            self.diverged_us = int(time_usec)
            self.ended = True
            return True
        return False

    def on_tick(self, tick: TickRow) -> bool:
        """A controller tick; True when it ends the flight."""
        if tick.mode == mav.TANDEM_MODE_MISSION:
            self.ticks.append(tick)
            return False
        if self.ticks:
            self.ended = True
            return True
        return False

    @property
    def start_us(self) -> int | None:
        """Sim time of the flight's first tick (or of its divergence when it had none)."""
        return self.ticks[0].time_usec if self.ticks else self.diverged_us


def flight_summary(
    window: FlightWindow,
    states: dict[int, SimStateArrays],
    *,
    reason: str | None,
    trajectory: str,
    controller: str,
    duration_s: float,
    bounds: StateBounds,
    wall_s: float | None,
    recording: str | None,
) -> dict:
    """The summary of a flight: each tick joined with the state of its ``time_usec``
    (``states``; ticks without one are left out), metrics from :func:`summarize`.
    ``controller`` is named when the flight had no tick."""
    samples, _ = flight_samples(window, states)
    diverged = window.diverged_us is not None
    if window.ticks:
        controller = CONTROLLER_NAMES.get(window.ticks[-1].controller, controller)
    return {
        "controller": controller,
        "trajectory": trajectory,
        "result": "diverged" if diverged else "completed",
        "diverged_at_s": (window.diverged_us - window.start_us) * 1e-6 if diverged else None,
        "reason": reason,
        **summarize(samples, bounds, duration_s),
        "wall_s": wall_s,
        "recording": recording,
    }


def flight_samples(
    window: FlightWindow, states: dict[int, SimStateArrays]
) -> tuple[FlightSamples, list[int]]:
    """The flight's rows in sim-time order and the state time of each row."""
    samples = FlightSamples()
    used = []
    start_us = window.start_us
    for tick in sorted(window.ticks, key=lambda t: t.time_usec):
        state = states.get(tick.time_usec)
        if state is None:
            continue
        samples.add(
            (tick.time_usec - start_us) * 1e-6,
            state.payload_pos,
            tick.ref_pos,
            state.quad_pos,
            state.rotor_speed,
            tick.solve_time if tick.qp_status != mav.TANDEM_QP_STATUS_NOT_RUN else float("nan"),
            tick.latency,
            tick.missed_deadlines,
        )
        used.append(tick.time_usec)
    return samples, used


@dataclass
class FlightSamples:
    """Per-tick rows, world frame z up, SI; ``t_s`` is seconds since the mission start."""

    t_s: list = field(default_factory=list)
    payload_pos: list = field(default_factory=list)  # (3,) m
    ref_pos: list = field(default_factory=list)  # (3,) m, the reference the tick flew
    quad_pos: list = field(default_factory=list)  # (2, 3) m
    rotor_speed: list = field(default_factory=list)  # (8,) rad/s
    solve_time_s: list = field(default_factory=list)  # MPC solve time, NaN when not run
    latency_s: list = field(default_factory=list)  # state receipt -> command publish, wall
    missed_deadlines: int = 0

    def add(
        self, t_s, payload_pos, ref_pos, quad_pos, rotor_speed, solve_time_s, latency_s, missed
    ):
        self.t_s.append(float(t_s))
        self.payload_pos.append(np.asarray(payload_pos, float))
        self.ref_pos.append(np.asarray(ref_pos, float))
        self.quad_pos.append(np.asarray(quad_pos, float).reshape(2, 3))
        self.rotor_speed.append(np.asarray(rotor_speed, float))
        self.solve_time_s.append(float(solve_time_s))
        self.latency_s.append(float(latency_s))
        self.missed_deadlines = int(missed)

    def __len__(self) -> int:
        return len(self.t_s)


def _rmse(err: np.ndarray) -> float | None:
    if err.size == 0:
        return None
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def _band_violation(values: np.ndarray, lo: float, hi: float) -> float:
    if values.size == 0:
        return 0.0
    return float(max(0.0, np.max(lo - values), np.max(values - hi)))


def summarize(samples: FlightSamples, bounds: StateBounds, duration_s: float) -> dict:
    """Metrics of one flight (keys of ``fly --json`` that come from the samples)."""
    n = len(samples)
    t = np.asarray(samples.t_s, float)
    pos = np.asarray(samples.payload_pos, float).reshape(n, 3)
    ref = np.asarray(samples.ref_pos, float).reshape(n, 3)
    quads = np.asarray(samples.quad_pos, float).reshape(n, 2, 3)
    rotors = np.asarray(samples.rotor_speed, float).reshape(n, 8)
    ref_clipped = ref.copy()
    ref_clipped[:, 0] = np.maximum(ref_clipped[:, 0], bounds.payload_x_min_m)
    last10 = t >= duration_s - 10.0
    alpha, beta = cable_angles(quads, pos) if n else (np.zeros((0, 2)), np.zeros((0, 2)))
    alpha_deg, beta_deg = np.degrees(alpha), np.degrees(beta)
    beta_violation = max(
        _band_violation(beta_deg[:, 0], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
        _band_violation(-beta_deg[:, 1], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
    )
    solve = np.asarray(samples.solve_time_s, float)
    solve = solve[np.isfinite(solve) & (solve > 0)] * 1e3
    steps = np.abs(np.diff(rotors, axis=0)) if n > 1 else np.zeros((0, 8))

    latency = np.asarray(samples.latency_s, float) * 1e3

    def pct(q, values=solve):
        return float(np.percentile(values, q)) if values.size else None

    return {
        "rmse_m": _rmse(pos - ref),
        "rmse_clipped_m": _rmse(pos - ref_clipped),
        "rmse_clipped_last10_m": _rmse((pos - ref_clipped)[last10]),
        "max_violation": {
            "x_m": float(max(0.0, np.max(bounds.payload_x_min_m - pos[:, 0]))) if n else 0.0,
            "alpha_deg": _band_violation(alpha_deg, bounds.alpha_min_deg, bounds.alpha_max_deg),
            "beta_deg": beta_violation,
        },
        "rotor_min_rad_s": float(rotors.min()) if n else None,
        "rotor_max_rad_s": float(rotors.max()) if n else None,
        "rotor_step_max_rad_s": float(steps.max()) if steps.size else 0.0,
        "solve_ms": {
            "p50": pct(50),
            "p99": pct(99),
            "max": float(solve.max()) if solve.size else None,
        },
        "latency_ms": {"p50": pct(50, latency), "p99": pct(99, latency)},
        "missed_deadlines": samples.missed_deadlines,
        "ticks": n,
        "sim_s": float(t[-1]) if n else 0.0,
    }


def clean_summary(summary: dict) -> dict:
    """JSON-safe copy of a summary (numpy numbers as floats, NaN and inf as None), as
    ``fly --json`` prints it."""
    clean = json.loads(json.dumps(summary, default=float), parse_constant=lambda c: None)
    return {
        k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in clean.items()
    }
