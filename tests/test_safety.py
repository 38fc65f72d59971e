"""The safety set of a flight (ground/safety.py) and its verdict (ground/limits.py), against
closed forms of the trim geometry, and on a real gust flight through the stack."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground.flight_result import FlightSummary, Result, Safety, Tracking
from ground.limits import load_limits, verdict
from ground.safety import SAFETY_KEYS, safety_metrics
from messages.state import SimStateArrays, SimStateColumns
from tests.sil import Node, gcs, make_config_dir, summary_of, wait_heard

L = 1.0  # m, cable length


def state(tilt_deg: float = 0.0, tension=(1.387, 1.387), beta_deg: float = 45.0) -> SimStateArrays:
    """The trim geometry (alpha = 90 deg, beta = +-beta_deg, payload at the origin), quad 1
    rolled by ``tilt_deg`` about x."""
    b = math.radians(beta_deg)
    quads = np.array(
        [[0.0, L * math.cos(b), L * math.sin(b)], [0.0, -L * math.cos(b), L * math.sin(b)]]
    )
    half = math.radians(tilt_deg) / 2
    q = np.array([[math.cos(half), math.sin(half), 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    return SimStateArrays(
        time_usec=0, tick=0, quad_pos=quads, quad_vel=np.zeros((2, 3)), quad_q=q,
        quad_rates=np.zeros((2, 3)), payload_pos=np.zeros(3), payload_vel=np.zeros(3),
        cable_tension=np.array(tension), cable_taut=np.ones(2, bool), rotor_speed=np.zeros(8),
        sim_status=0,
    )  # fmt: skip


def test_trim_geometry_matches_its_closed_forms():
    m = safety_metrics(SimStateColumns.of([state(tilt_deg=30.0, tension=(1.387, 0.5))]))
    assert m["min_quad_separation_m"] == pytest.approx(2 * L * math.cos(math.radians(45)))
    # the cables are 90 deg apart: quad 1 lies L from the line of the other cable
    assert m["min_cable_clearance_m"] == pytest.approx(L)
    assert m["min_cable_tension_n"] == pytest.approx(0.5)
    assert m["max_tilt_deg"] == pytest.approx(30.0)
    assert m["min_payload_below_m"] == pytest.approx(L * math.sin(math.radians(45)))


def test_extremes_over_states_skip_non_finite_ones_and_none_without_states():
    closer = state(beta_deg=70.0)  # quads 2 L cos 70 = 0.68 m apart
    broken = state()
    broken.quad_pos[0, 0] = np.nan
    m = safety_metrics(SimStateColumns.of([state(), closer, broken]))
    assert m["min_quad_separation_m"] == pytest.approx(2 * L * math.cos(math.radians(70)))
    assert safety_metrics(SimStateColumns.of([broken])) == dict.fromkeys(SAFETY_KEYS)


def test_the_verdict_names_the_safety_limit_first():
    limits = load_limits()

    def summary(*states):
        return FlightSummary(
            "mpc", "spiral", Result.COMPLETED, sim_s=30.0,
            tracking=Tracking(rmse_clipped_last10_m=1.0), safety=Safety(**safety_metrics(SimStateColumns.of(states))),
        )  # fmt: skip

    breach = verdict(summary(state(tension=(1.3, 0.0))), limits)
    assert breach == ("tension", "safety.min_cable_tension_n 0 N < 0.2 N")
    breach = verdict(summary(state(tilt_deg=50.0)), limits)
    assert breach == ("tilt", "safety.max_tilt_deg 50 deg > 45 deg")
    breach = verdict(summary(state(beta_deg=80.0)), limits)  # 2 L cos 80 = 0.35 m apart
    assert breach == ("separation", "safety.min_quad_separation_m 0.3473 m < 0.6 m")
    kind, text = verdict(summary(state()), limits)
    assert kind == "tracking" and text.startswith("rmse_clipped_last10_m")


@pytest.mark.slow
def test_a_gust_flight_stays_within_the_safety_set(tmp_path):
    """Gusts of 0.1 N (sigma, tau 1 s) on the blended spiral, the default cascade: tracking
    is past its limit (issue 21's gust targets are not met), nothing collides or goes slack."""
    cfg = make_config_dir(
        tmp_path, **{"sim.toml": [(r"^gust_force_std_n = [^\s#]+", "gust_force_std_n = 0.1")]}
    )
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
    try:
        assert wait_heard(cfg, ("sim", "fc"), 60), fc.log()
        s = summary_of(gcs(cfg, "fly", "spiral", "--duration", "15", "--json"))
    finally:
        fc.stop()
        sim.stop()
    assert s["result"] in ("completed", "degraded"), s
    assert not (s["limit"] or "").startswith("safety."), s["limit"]
    limits = load_limits(cfg)
    safe = s["safety"]
    assert safe["min_quad_separation_m"] >= limits.quad_separation_min_m
    assert safe["min_cable_tension_n"] >= limits.cable_tension_min_n
    assert safe["max_tilt_deg"] <= limits.tilt_max_deg
    assert safe["min_quad_separation_m"] < 1.41  # the gusts moved the quads (trim: 1.414 m)


def test_the_preset_a_flight_is_judged_by_comes_from_fly_and_demo():
    """``fly --preset`` (and ``demo --preset``, which starts that stack) name the limits.toml
    table the flight is judged by; without it, the default's (no bands)."""
    from ground.cli import build_parser, flight_options
    from ground.trajectory_spec import TrajectorySpec

    parser = build_parser()
    for argv, preset in (
        (["fly", "spiral", "--preset", "paper"], "paper"),
        (["fly", "csv", "m.csv", "--preset", "held"], "held"),
        (["demo", "--preset", "paper"], "paper"),
        (["fly", "figure8"], None),
    ):
        args = parser.parse_args(argv)
        assert flight_options(args, TrajectorySpec.of("spiral")).preset == preset, argv
        assert load_limits(preset=preset).bands_judged is (preset is not None)
