"""Flight summaries measure the truth between ticks and judge it against config/limits.toml."""

from __future__ import annotations

import numpy as np
import pytest

from common.bounds import load_bounds
from ground.flight_result import FlightSummary, Result, Tracking, Violation
from ground.limits import load_limits, verdict
from ground.summary import FlightWindow, TickRow, TruthTrack, flight_summary
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays, SimStateColumns
from messages.truth import encode_truth_samples

BOUNDS = load_bounds()
PERIOD_US = 200_000


def _flight(duration_s: float, wobble_m: float):
    """Ticks on a circle reference; the payload is on it at every tick but ``wobble_m`` off
    in y between ticks (a sine at 10 Hz that is zero at the ticks)."""
    window, states, truth = FlightWindow(), {}, TruthTrack()
    n = round(duration_s / 0.2)
    for k in range(n):
        t = k * 0.2
        ref = np.array([1.0 + np.cos(t / 3), np.sin(t / 3), 0.0])
        us = 1_000_000 + k * PERIOD_US
        window.on_tick(TickRow(us, mav.TANDEM_MODE_MISSION, 0, 0, ref, 1e-3, 1e-3, 0))
        quads = ref + np.array([[-0.7071, 0.0, 0.7071], [0.7071, 0.0, 0.7071]])
        states[us] = SimStateArrays(
            us, k, quads, np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)),
            ref, np.zeros(3), np.ones(2), np.ones(2, bool), np.full(8, 449.0),
            mav.TANDEM_SIM_STATUS_RUNNING,
        )  # fmt: skip
    t = np.arange(0.0, (n - 1) * 0.2 + 1e-9, 0.02)
    pos = np.stack(
        [1.0 + np.cos(t / 3), np.sin(t / 3) + wobble_m * np.sin(2 * np.pi * 5 * t), 0 * t], 1
    )
    angles = np.tile(np.radians([90.0, 45.0, 90.0, -45.0]), (len(t), 1))
    for msg in encode_truth_samples(1.0 + t, pos, angles, 20_000):
        truth.add(msg)
    return window, states, truth


def _summary(window, states, truth, duration_s, limits=None):
    return flight_summary(
        window, SimStateColumns.of(list(states.values())), reason=None, trajectory="spiral",
        controller="mpc",
        duration_s=duration_s, bounds=BOUNDS, wall_s=None, recording=None, truth=truth,
        limits=limits,
    )  # fmt: skip


def test_the_truth_sees_what_the_ticks_miss():
    window, states, truth = _flight(20.0, 0.01)
    s = _summary(window, states, truth, 20.0)
    tr = s.tracking
    assert tr.metrics_source == "truth" and tr.truth_rate_hz == pytest.approx(50.0)
    assert tr.rmse_clipped_last10_ticks_m < 1e-6  # on the reference at every tick
    assert tr.rmse_clipped_last10_m == pytest.approx(0.01 / np.sqrt(2), rel=0.02)
    assert tr.mean_offset_last10_m < 1e-3


def test_outside_the_limits_is_degraded_with_the_limit_named():
    limits = load_limits()
    window, states, truth = _flight(20.0, 0.1)  # 71 mm RMSE > 50 mm
    s = _summary(window, states, truth, 20.0, limits)
    assert s.result == Result.DEGRADED and s.limit.startswith("rmse_clipped_last10_m 0.07")
    assert s.broke == "tracking"
    window, states, truth = _flight(20.0, 0.01)
    assert _summary(window, states, truth, 20.0, limits).result == Result.COMPLETED
    window, states, truth = _flight(6.0, 0.1)  # too short for the RMSE judgement
    assert _summary(window, states, truth, 6.0, limits).result == Result.COMPLETED


def test_the_default_is_not_judged_on_the_bands_the_paper_preset_is():
    """The default's QP constrains the safety set, not the paper's bands: a 6 deg alpha excess
    is reported, not judged; the paper and held presets' QPs hold the bands and are judged on
    them. The x bound is everyone's."""

    def flown(violation: Violation) -> FlightSummary:
        tracking = Tracking(rmse_clipped_last10_m=0.001, max_violation=violation)
        return FlightSummary("mpc", "spiral", Result.COMPLETED, sim_s=30.0, tracking=tracking)

    big_alpha = flown(Violation(alpha_deg=6.0))
    assert verdict(big_alpha, load_limits()) is None
    for preset in ("paper", "held"):
        broken = verdict(big_alpha, load_limits(preset=preset))
        assert broken == ("band", "max_violation.alpha_deg 6 deg > 5 deg")
    past_x = flown(Violation(x_m=0.03))
    assert verdict(past_x, load_limits()) == ("x_bound", "max_violation.x_m 0.03 m > 0.02 m")


def test_a_tick_stamp_repeated_after_a_stall_is_summarised_not_a_traceback():
    """A real-time fc that re-answers one state after a stall sends two statuses with the
    same time_usec: the truth's reference spline takes the tick once (the summary crashed
    with "x must be strictly increasing")."""
    window, states, truth = _flight(20.0, 0.01)
    again = window.ticks[50]
    window.on_tick(TickRow(again.time_usec, again.mode, 0, 0, again.ref_pos, 1e-3, 1e-3, 0))
    s = _summary(window, states, truth, 20.0)
    assert s.tracking.metrics_source == "truth"
    assert s.tracking.rmse_clipped_last10_m == pytest.approx(0.01 / np.sqrt(2), rel=0.02)


def test_truth_track_drops_non_finite_samples_and_keeps_the_rest():
    t = 1.0 + np.arange(8) * 0.02
    pos, ang = np.zeros((8, 3)), np.zeros((8, 4))
    pos[2, 1], ang[5, 3] = np.nan, np.inf
    truth = TruthTrack()
    for msg in encode_truth_samples(t, pos, ang, 20_000):
        truth.add(msg)
    time_us, _, _ = truth.between(0, 10_000_000)
    assert time_us.tolist() == [1_000_000 + k * 20_000 for k in range(8) if k not in (2, 5)]
