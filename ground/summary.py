"""The end of a flight and its summary: the one rule and the one summary of ``fly --json``,
``report`` and ``compare``.

:class:`FlightWindow` decides which controller ticks belong to the flight and when it ended;
:func:`flight_summary` joins each tick with the simulator state of the same ``time_usec`` and
computes the metrics (:func:`summarize`). Live flights feed both from the bus
(:mod:`ground.flight`), recordings from the rows read back (:mod:`ground.report`).

Tracking metrics (RMSE, mean offset, bound violations) come from the simulator's truth
samples (:class:`TruthTrack`, TANDEM_TRUTH_SAMPLES at >= 50 Hz) when the flight has them, with
the reference between ticks from a cubic spline through the ticks' references (on the
default spiral 4e-8 m from the exact curve); ``metrics_source`` says which ("truth" or
"ticks"), and the tick-sampled RMSE stays as ``rmse_clipped_last10_ticks_m``. A completed
flight outside ``config/limits.toml`` is ``degraded``, names the broken ``limit`` and what
broke (``broke``: separation, clearance, tension, payload_below, tilt, tracking, x_bound, band).
The safety set (``safety``: min quad separation, cable clearance and tension, max tilt, min
payload drop) comes from every simulator state of the flight (:mod:`ground.safety`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from common.bounds import StateBounds
from ground.flight_result import (
    FlightSummary,
    Result,
    Rotors,
    Safety,
    Solver,
    Timing,
    Tracking,
    Violation,
)
from ground.limits import TrackingLimits, verdict
from ground.safety import safety_metrics
from ground.spline import not_a_knot_at
from messages.dialect import CONTROLLER_NAMES
from messages.state import SimStateColumns, cable_angles
from messages.truth import decode_truth_samples
from messages.vocabulary import Mode, QpStatus, SimStatus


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


FALLBACK_STATUSES = (QpStatus.FALLBACK_SHIFTED, QpStatus.FALLBACK_TRIM)


class TruthTrack:
    """The simulator's truth samples as they arrive (any order; duplicates kept once)."""

    def __init__(self):
        self._rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # time_us -> (pos, angles)

    def add(self, msg) -> None:
        """Fold in one decoded TANDEM_TRUTH_SAMPLES; non-finite samples are dropped."""
        t, pos, ang = decode_truth_samples(msg)
        finite = np.isfinite(pos).all(axis=1) & np.isfinite(ang).all(axis=1)
        for ti, p, a, ok in zip(t.tolist(), pos, ang, finite.tolist(), strict=True):
            if ok:
                self._rows[round(ti * 1e6)] = (p, a)

    def __len__(self) -> int:
        return len(self._rows)

    def between(self, start_us: int, end_us: int):
        """(time_us (K,), payload_pos (K, 3) m, cable_angles (K, 4) rad) in [start, end]."""
        rows = dict(self._rows)  # (a copy: a callback still running may add to it)
        keys = sorted(k for k in rows if start_us <= k <= end_us)
        pos = np.array([rows[k][0] for k in keys]).reshape(-1, 3)
        ang = np.array([rows[k][1] for k in keys]).reshape(-1, 4)
        return np.array(keys, dtype=np.int64), pos, ang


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
        if sim_status == SimStatus.DIVERGED and self.diverged_us is None:
            self.diverged_us = int(time_usec)
            self.ended = True
            return True
        return False

    def on_tick(self, tick: TickRow) -> bool:
        """A controller tick; True when it ends the flight."""
        if tick.mode == Mode.MISSION:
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
    states: SimStateColumns,
    *,
    reason: str | None,
    trajectory: str,
    controller: str,
    duration_s: float,
    bounds: StateBounds,
    wall_s: float | None,
    recording: str | None,
    truth: TruthTrack | None = None,
    limits: TrackingLimits | None = None,
    period_s: float = 0.2,
    interrupted: str | None = None,
) -> FlightSummary:
    """The summary of a flight: each tick joined with the state of its ``time_usec``
    (``states``, every simulator state heard; ticks without one are left out), metrics from :func:`summarize` (on the
    ``truth`` samples from the first tick to the last, or to the divergence within one
    ``period_s`` after it, when there are any), the verdict against ``limits``. ``controller`` is named when the flight had
    no tick. A flight that did not diverge is ``interrupted`` (exit 1) when ``interrupted``
    gives a reason (e.g. "recording cut") or its mission did not run to its end
    (:func:`cut_short`); ``completed`` needs the whole mission."""
    samples, _ = flight_samples(window, states)
    diverged_us = window.diverged_us
    diverged = diverged_us is not None
    start_us = window.start_us  # None only for a flight without ticks and divergence
    if window.ticks:
        controller = CONTROLLER_NAMES.get(window.ticks[-1].controller, controller)
    truth_rows = None
    flown = np.zeros(len(states), bool)
    if window.ticks:
        # from the first to the last tick: where the ticks give the reference (after the
        # last one a held reference would count as error); up to the divergence
        end_us = max(t.time_usec for t in window.ticks)
        if diverged_us is not None:
            end_us = max(end_us, min(end_us + round(period_s * 1e6), diverged_us))
        first_us = window.ticks[0].time_usec
        if truth is not None:
            truth_rows = truth.between(first_us, end_us)
        flown = (first_us <= states.time_usec) & (states.time_usec <= end_us)
    m = summarize(samples, bounds, duration_s, truth_rows, start_us)
    summary = FlightSummary(
        controller=controller,
        trajectory=trajectory,
        result=Result.DIVERGED if diverged else Result.COMPLETED,
        diverged_at_s=(
            (diverged_us - start_us) * 1e-6
            if diverged_us is not None and start_us is not None
            else None
        ),
        reason=reason,
        tracking=m.tracking,
        rotors=m.rotors,
        solver=Solver(
            *m.solve_ms, fallback_ticks=sum(t.qp_status in FALLBACK_STATUSES for t in window.ticks)
        ),
        timing=Timing(*m.latency_ms, missed_deadlines=m.missed_deadlines, wall_s=wall_s),
        ticks=m.ticks,
        sim_s=m.sim_s,
        safety=Safety(**safety_metrics(states.take(flown))),
        recording=recording,
    )
    cut = None if diverged else interrupted or cut_short(window, duration_s, period_s)
    if cut is not None:
        return replace(summary, result=Result.INTERRUPTED, reason=cut)
    if not diverged and limits is not None and len(samples):
        broken = verdict(summary, limits)
        if broken is not None:
            return replace(summary, result=Result.DEGRADED, broke=broken.kind, limit=broken.limit)
    return summary


def cut_short(window: FlightWindow, duration_s: float, period_s: float) -> str | None:
    """Why a flight that did not diverge did not run its mission to the end, or None: its
    MISSION ticks must cover the mission's duration to within one and a half control periods
    (in real time a tick is stamped with the newest state's time, which lags the command's
    time by up to a state interval, so the span of the stamps jitters by that much)."""
    if not window.ticks:
        return "the mission never ran (no MISSION tick)"
    times = [t.time_usec for t in window.ticks]
    flown_s = (max(times) - min(times)) * 1e-6 + period_s
    if flown_s < duration_s - 1.5 * period_s:
        return f"mode changed at {flown_s:.1f} s of {duration_s:.1f} s (mission not finished)"
    return None


def flight_samples(
    window: FlightWindow, states: SimStateColumns
) -> tuple[FlightSamples, list[int]]:
    """The flight's rows in sim-time order and the state time of each row (the state of a
    tick's ``time_usec`` in ``states``: the last one of that time)."""
    samples = FlightSamples()
    used = []
    start_us = window.ticks[0].time_usec if window.ticks else 0  # window.start_us for a tick
    row_of = {us: k for k, us in enumerate(states.time_usec.tolist())}  # the last one wins
    for tick in sorted(window.ticks, key=lambda t: t.time_usec):
        k = row_of.get(tick.time_usec)
        if k is None:
            continue
        samples.add(
            (tick.time_usec - start_us) * 1e-6,
            states.payload_pos[k],
            tick.ref_pos,
            states.quad_pos[k],
            states.rotor_speed[k],
            tick.solve_time if tick.qp_status != QpStatus.NOT_RUN else float("nan"),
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
    missed_deadlines: int = 0  # during the flight (the fc's counter is cumulative)
    _missed_at_start: int | None = None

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
        if self._missed_at_start is None:
            self._missed_at_start = int(missed)
        self.missed_deadlines = max(0, int(missed) - self._missed_at_start)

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


def _tracking(
    t_s, pos, ref, alpha_deg, beta_deg, bounds: StateBounds, duration_s: float
) -> Tracking:
    """RMSEs, last-10-s mean offset and bound violations of payload ``pos`` (K, 3) against
    ``ref`` (K, 3) at times ``t_s`` (K,) since the start; cable angles (K, 2) deg."""
    ref_clipped = ref.copy()
    ref_clipped[:, 0] = np.maximum(ref_clipped[:, 0], bounds.payload_x_min_m)
    err = pos - ref_clipped
    last10 = t_s >= duration_s - 10.0
    n = len(t_s)
    beta_violation = max(
        _band_violation(beta_deg[:, 0], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
        _band_violation(-beta_deg[:, 1], bounds.beta_abs_min_deg, bounds.beta_abs_max_deg),
    )
    return Tracking(
        rmse_m=_rmse(pos - ref),
        rmse_clipped_m=_rmse(err),
        rmse_clipped_last10_m=_rmse(err[last10]),
        mean_offset_last10_m=float(np.linalg.norm(err[last10].mean(axis=0)))
        if last10.any()
        else None,
        max_violation=Violation(
            x_m=float(max(0.0, np.max(bounds.payload_x_min_m - pos[:, 0]))) if n else 0.0,
            alpha_deg=_band_violation(alpha_deg, bounds.alpha_min_deg, bounds.alpha_max_deg),
            beta_deg=beta_violation,
        ),
    )


def _reference_at(t_s: np.ndarray, tick_t_s: np.ndarray, tick_ref: np.ndarray) -> np.ndarray:
    """The reference (K, 3) at ``t_s`` from the ticks' references: a cubic spline (linear with
    fewer than 4 ticks), held at the ends. Ticks of the same stamp (a real-time fc re-answering
    one state after a stall) count once, the last one; out-of-order stamps are sorted."""
    order = np.argsort(tick_t_s, kind="stable")
    t_sorted, ref_sorted = np.asarray(tick_t_s)[order], np.asarray(tick_ref)[order]
    last = np.append(t_sorted[1:] != t_sorted[:-1], True)  # the last of each stamp
    tick_t_s, tick_ref = t_sorted[last], ref_sorted[last]
    if len(tick_t_s) >= 4:
        return not_a_knot_at(np.clip(t_s, tick_t_s[0], tick_t_s[-1]), tick_t_s, tick_ref)
    return np.stack([np.interp(t_s, tick_t_s, tick_ref[:, i]) for i in range(3)], axis=1)


class SampleMetrics(NamedTuple):
    """What :func:`summarize` measures on a flight's rows: solve times (p50, p99, max) ms,
    latencies (p50, p99) ms, deadlines missed in the flight, rows, sim s of the last row."""

    tracking: Tracking
    rotors: Rotors
    solve_ms: tuple[float | None, float | None, float | None]
    latency_ms: tuple[float | None, float | None]
    missed_deadlines: int
    ticks: int
    sim_s: float


def summarize(
    samples: FlightSamples,
    bounds: StateBounds,
    duration_s: float,
    truth=None,
    start_us: int | None = None,
) -> SampleMetrics:
    """Metrics of one flight's rows.

    ``truth`` (time_us (K,), payload_pos (K, 3), cable_angles (K, 4) rad), with the flight's
    ``start_us``: tracking metrics on those samples; without (or empty): on the ticks.
    """
    n = len(samples)
    t = np.asarray(samples.t_s, float)
    pos = np.asarray(samples.payload_pos, float).reshape(n, 3)
    ref = np.asarray(samples.ref_pos, float).reshape(n, 3)
    quads = np.asarray(samples.quad_pos, float).reshape(n, 2, 3)
    rotors = np.asarray(samples.rotor_speed, float).reshape(n, 8)
    alpha, beta = cable_angles(quads, pos) if n else (np.zeros((0, 2)), np.zeros((0, 2)))
    ticks = _tracking(t, pos, ref, np.degrees(alpha), np.degrees(beta), bounds, duration_s)
    source = "ticks"
    tracking = ticks
    if truth is not None and len(truth[0]) and n:
        time_us, truth_pos, angles = truth
        assert start_us is not None, "truth samples are timed from the flight's start"
        t_truth = (time_us - start_us) * 1e-6
        ang = np.degrees(angles)
        tracking = _tracking(
            t_truth, truth_pos, _reference_at(t_truth, t, ref), ang[:, [0, 2]], ang[:, [1, 3]],
            bounds, duration_s,
        )  # fmt: skip
        source = "truth"
    solve = np.asarray(samples.solve_time_s, float)
    solve = solve[np.isfinite(solve) & (solve > 0)] * 1e3
    steps = np.abs(np.diff(rotors, axis=0)) if n > 1 else np.zeros((0, 8))

    latency = np.asarray(samples.latency_s, float) * 1e3

    def pct(q, values=solve):
        return float(np.percentile(values, q)) if values.size else None

    truth_n = len(truth[0]) if source == "truth" else 0
    truth_span = (truth[0][-1] - truth[0][0]) * 1e-6 if truth_n > 1 else 0.0
    return SampleMetrics(
        tracking=replace(
            tracking,
            metrics_source=source,
            truth_samples=truth_n,
            truth_rate_hz=float((truth_n - 1) / truth_span) if truth_span > 0 else None,
            rmse_clipped_last10_ticks_m=ticks.rmse_clipped_last10_m,
        ),
        rotors=Rotors(
            min_rad_s=float(rotors.min()) if n else None,
            max_rad_s=float(rotors.max()) if n else None,
            step_max_rad_s=float(steps.max()) if steps.size else 0.0,
        ),
        solve_ms=(pct(50), pct(99), float(solve.max()) if solve.size else None),
        latency_ms=(pct(50, latency), pct(99, latency)),
        missed_deadlines=samples.missed_deadlines,
        ticks=n,
        sim_s=float(t[-1]) if n else 0.0,
    )


def summary_table(summary: FlightSummary) -> str:
    """The summary as ``fly``, ``demo`` and ``report`` print it for a person: one aligned
    line per metric (of its JSON values: NaN and inf are "n/a")."""
    s = FlightSummary.from_json(summary.json_dict())
    tr, mv, safe, sol = s.tracking, s.tracking.max_violation, s.safety, s.solver
    rows = [
        ("result", _result_text(s)),
        ("controller / trajectory", f"{s.controller} / {s.trajectory}"),
        (
            "metrics from",
            f"truth ({tr.truth_samples} samples, {_fmt(tr.truth_rate_hz, 'Hz', '.0f')})"
            if tr.metrics_source == "truth"
            else "controller ticks",
        ),
        ("RMSE (clipped, last 10 s)", _fmt(tr.rmse_clipped_last10_m, "m")),
        ("RMSE (clipped / raw)", f"{_fmt(tr.rmse_clipped_m, 'm')} / {_fmt(tr.rmse_m, 'm')}"),
        (
            "max violation x / alpha / beta",
            f"{_fmt(mv.x_m, 'm', '.4f')} / {_fmt(mv.alpha_deg, 'deg', '.3f')} / "
            f"{_fmt(mv.beta_deg, 'deg', '.3f')}",
        ),
        (
            "min separation / clearance / tension",
            f"{_fmt(safe.min_quad_separation_m, 'm', '.3f')} / "
            f"{_fmt(safe.min_cable_clearance_m, 'm', '.3f')} / "
            f"{_fmt(safe.min_cable_tension_n, 'N', '.3f')}",
        ),
        ("max tilt", _fmt(safe.max_tilt_deg, "deg", ".1f")),
        (
            "rotor speed range",
            f"{_fmt(s.rotors.min_rad_s, '')} .. {_fmt(s.rotors.max_rad_s, 'rad/s')}",
        ),
        (
            "solve time p50 / p99 / max",
            " / ".join(_fmt(v, "") for v in (sol.p50_ms, sol.p99_ms, sol.max_ms)) + " ms",
        ),
        (
            "ticks / sim / wall",
            f"{s.ticks} / {s.sim_s:.1f} s / {_fmt(s.timing.wall_s, 's', '.1f')}",
        ),
        (
            "missed deadlines / fallback ticks",
            f"{s.timing.missed_deadlines} / {sol.fallback_ticks}",
        ),
        ("recording", str(s.recording)),
    ]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _result_text(s: FlightSummary) -> str:
    """The result and why: where a flight diverged, why it was cut, which limit it broke."""
    if s.result == Result.DIVERGED:
        return f"{s.result} at {s.diverged_at_s:.2f} s: {s.reason}"
    if s.result == Result.INTERRUPTED:
        return f"{s.result}: {s.reason}"
    if s.result == Result.DEGRADED:
        return f"{s.result} ({s.broke}): {s.limit} outside its limit"
    return str(s.result)


def _fmt(value, unit: str, spec: str = ".4g") -> str:
    return "n/a" if value is None else f"{value:{spec}}{' ' + unit if unit else ''}"
