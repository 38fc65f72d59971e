"""Robust flight through real processes: the simulator alone flies a changed plant (its own
sim.toml [plant]), the truth-sampled summary judges it, and a flight outside
config/limits.toml reports "degraded", names the limit and exits 1."""

from __future__ import annotations

import shutil

import pytest

from tests.sil import Node, gcs, make_config_dir, summary_of, wait_heard


@pytest.fixture(scope="module")
def inertia_stack(tmp_path_factory):
    """One lockstep sim + fc whose plant has quad inertia x1.2 (the fc's model is nominal):
    held 5 Hz rotor speeds leave it ~4 m off from the step start (issue 21); the default
    cascade (the inner loop at timing.toml's actuator rate) flies it."""
    tmp = tmp_path_factory.mktemp("robust")
    cfg = make_config_dir(
        tmp, **{"sim.toml": [(r"^quad_inertia = \[[^\]]*\]", "quad_inertia = [1.2, 1.2, 1.2]")]}
    )
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp)
    assert wait_heard(cfg, ("sim", "fc"), 60), fc.log()
    yield cfg, tmp
    fc.stop()
    sim.stop()


def test_step_start_with_inertia_x1_2_completes_within_its_limits(inertia_stack):
    """The paper's 1 m step start (`demo`'s 30 s flight) on the heavier plant: the default's
    cables swing wider than the held bands allowed (no band: the safety set), so the last
    10 s of a 15 s flight still hold the transient (13.8 mm); of the 30 s flight, 2.4 mm."""
    cfg, _ = inertia_stack
    fly = gcs(cfg, "fly", "spiral", "--no-blend", "--duration", "30", "--json")
    s = summary_of(fly)
    assert fly.returncode == 0, fly.stderr
    assert s["result"] == "completed" and s["limit"] is None and s["broke"] is None
    assert s["rmse_clipped_last10_m"] <= 0.01
    # within limits.toml's safety set (judged above), with the margins the QP's rows keep
    safe = s["safety"]
    assert safe["min_quad_separation_m"] >= 0.8 and safe["min_cable_tension_n"] >= 0.4
    assert safe["max_tilt_deg"] <= 35.0


def test_blended_spiral_with_inertia_x1_2_completes_within_its_limits(inertia_stack):
    cfg, _ = inertia_stack
    fly = gcs(cfg, "fly", "spiral", "--duration", "20", "--json")
    s = summary_of(fly)
    assert fly.returncode == 0, fly.stderr
    assert s["result"] == "completed" and s["limit"] is None
    assert s["metrics_source"] == "truth" and s["truth_rate_hz"] == pytest.approx(50.0)
    # 50 Hz truth from the first tick to the last (19.8 s: after it the reference is unknown)
    assert s["truth_samples"] >= round((20 - 0.2) * 50)
    assert s["rmse_clipped_last10_m"] <= 0.01
    assert s["missed_deadlines"] == 0 and s["fallback_ticks"] == 0


def test_a_flight_outside_the_limits_is_degraded_and_exits_1(inertia_stack):
    """The same kind of flight judged by a ground station with a 0.1 mm RMSE limit."""
    cfg, tmp = inertia_stack
    strict = tmp / "strict"
    shutil.copytree(cfg, strict)
    limits = (strict / "limits.toml").read_text()
    (strict / "limits.toml").write_text(
        limits.replace("rmse_clipped_last10_max_m = 0.05", "rmse_clipped_last10_max_m = 0.0001")
    )
    fly = gcs(strict, "fly", "spiral", "--duration", "16", "--json")
    s = summary_of(fly)
    assert fly.returncode == 1, fly.stderr
    assert s["result"] == "degraded" and s["broke"] == "tracking"
    assert s["limit"].startswith("rmse_clipped_last10_m ") and "> 0.0001 m" in s["limit"]
