"""The typed flight summary (ground/flight_result.py): its JSON is the one fly --json has
always printed (key order, numbers, NaN as null), its campaign row the flattened one, and
files written before read back."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from common.bounds import load_bounds
from ground.flight_result import FlightSummary, Result, Tracking, Violation
from ground.summary import FlightWindow, flight_summary, summary_table
from messages.state import SimStateColumns

ROOT = Path(__file__).resolve().parents[1]

# `tandem-gcs fly csv ... --json` of a mission that never ran, as main 4052ca9 printed it
NEVER_RAN = (
    '{"controller": "mpc", "trajectory": "csv", "result": "interrupted", "diverged_at_s": null, '
    '"reason": "the mission never ran (no MISSION tick)", "limit": null, "broke": null, '
    '"rmse_m": null, "rmse_clipped_m": null, "rmse_clipped_last10_m": null, '
    '"mean_offset_last10_m": null, "max_violation": {"x_m": 0.0, "alpha_deg": 0.0, '
    '"beta_deg": 0.0}, "metrics_source": "ticks", "truth_samples": 0, "truth_rate_hz": null, '
    '"rmse_clipped_last10_ticks_m": null, "rotor_min_rad_s": null, "rotor_max_rad_s": null, '
    '"rotor_step_max_rad_s": 0.0, "solve_ms": {"p50": null, "p99": null, "max": null}, '
    '"latency_ms": {"p50": null, "p99": null}, "missed_deadlines": 0, "ticks": 0, "sim_s": 0.0, '
    '"safety": {"min_quad_separation_m": null, "min_cable_clearance_m": null, '
    '"min_cable_tension_n": null, "max_tilt_deg": null, "min_payload_below_m": null}, '
    '"fallback_ticks": 0, "wall_s": 0.5, "recording": null}'
)


def never_ran() -> FlightSummary:
    return flight_summary(
        FlightWindow(), SimStateColumns.of([]), reason=None, trajectory="csv", controller="mpc", duration_s=5.0,
        bounds=load_bounds(), wall_s=0.5, recording=None,
    )  # fmt: skip


def test_the_json_is_the_one_fly_printed_before():
    s = never_ran()
    assert s.result == Result.INTERRUPTED and not s.succeeded
    assert s.to_json() == NEVER_RAN
    assert FlightSummary.from_json(NEVER_RAN) == s
    assert FlightSummary.from_json(NEVER_RAN).to_json() == NEVER_RAN


def test_nan_is_null_in_the_json_and_nan_in_the_row():
    s = replace(
        never_ran(),
        result=Result.COMPLETED,
        tracking=Tracking(rmse_m=math.nan, max_violation=Violation(x_m=math.inf)),
    )
    data = json.loads(s.to_json())
    assert data["rmse_m"] is None and data["max_violation"]["x_m"] is None
    assert data["result"] == "completed" and type(data["result"]) is str
    row = s.to_row()
    assert math.isnan(row["rmse_m"]) and row["max_violation_x_m"] == math.inf
    assert row["result"] == "completed" and type(row["result"]) is str
    assert "n/a / n/a" in summary_table(s)  # RMSE (clipped / raw): what the JSON says


def test_the_row_is_the_json_flattened_in_its_order():
    row = never_ran().to_row()
    names = list(row)
    assert names[:3] == ["controller", "trajectory", "result"]
    assert names.index("max_violation_x_m") < names.index("solve_ms_p50")
    assert names.index("latency_ms_p99") < names.index("safety_max_tilt_deg")
    assert names[-3:] == ["fallback_ticks", "wall_s", "recording"]
    assert len(names) == 37 and row["wall_s"] == 0.5 and row["reason"].startswith("the mission")


def test_a_summary_written_before_reads_back():
    """tests/data/summaries_before_broke.json: docs/paper/summaries.json as written before
    summaries named what ``broke`` (2026-12-24, bench/headline.py)."""
    old = json.loads((ROOT / "tests" / "data" / "summaries_before_broke.json").read_text())
    assert all("broke" not in entry for entry in old)
    for entry in old:
        s = FlightSummary.from_json(entry)
        assert s.broke is None and s.result == Result(entry["result"])
        again = s.json_dict()
        assert {k: v for k, v in again.items() if k != "broke"} == entry
        assert list(again).index("broke") == list(again).index("limit") + 1


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("[1, 2]", "a flight summary is a JSON object"),
        ('{"controller": "mpc", "trajectory": "spiral"}', "no 'result'"),
        ('{"controller": "mpc", "trajectory": "spiral", "result": "fine"}', "'fine'"),
    ],
)
def test_what_is_not_a_summary_is_a_clear_error(text, why):
    with pytest.raises(ValueError, match=why):
        FlightSummary.from_json(text)
