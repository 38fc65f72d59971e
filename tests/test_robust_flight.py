"""The default controller against plant/model mismatch, in process (the simulator's plant,
the fc's own laws and estimator, no bus; truth at 50 Hz). Process-level flights and the
degraded verdict: tests/test_robust_stack.py."""

from __future__ import annotations

import dataclasses
import math

from common.bounds import load_bounds
from flight.config import load_controller_config
from ground.limits import load_limits
from tests.inprocess_loop import fly

HEAVY_AND_WINDY = {
    "plant": {"payload_mass": 1.2},
    "disturbances": {"wind_force_payload_n": (1.0, 0.0, 0.0)},
}


def test_hover_with_heavier_payload_and_wind_has_no_steady_offset():
    robust = fly("hover", **HEAVY_AND_WINDY)
    cfg = load_controller_config()
    no_model = dataclasses.replace(
        cfg, offset_free=dataclasses.replace(cfg.offset_free, enabled=False)
    )
    plain = fly("hover", cfg=no_model, **HEAVY_AND_WINDY)
    print(
        f"mean offset {robust.mean_offset_m * 1e3:.3f} mm, {plain.mean_offset_m * 1e3:.1f} mm without"
    )
    assert robust.completed and plain.completed
    assert robust.mean_offset_m <= 2e-3
    assert plain.mean_offset_m > 50e-3  # without the disturbance model the same case is off


def test_blended_figure_eight_with_quad_inertia_x0_8_stays_within_the_limits():
    """The paper's weights lose this one (docs/architecture.md, Robust default: 1.445)."""
    f = fly("figure8", plant={"quad_inertia": (0.8, 0.8, 0.8)})
    limits, b = load_limits(), load_bounds()
    alpha_excess = max(b.alpha_min_deg - f.alpha_deg.min(), f.alpha_deg.max() - b.alpha_max_deg, 0)
    print(f"RMSE {f.rmse_last10_m * 1e3:.2f} mm, alpha excess {alpha_excess:.2f} deg")
    assert f.completed
    assert f.rmse_last10_m <= 10e-3
    assert alpha_excess <= limits.alpha_excess_max_deg


def test_a_lateral_wind_on_the_payload_is_held_with_the_cables_tilted_past_the_band():
    """0.2 N along y on the 0.2 kg payload needs the cables tilted atan(0.2 / 1.962) = 5.8 deg,
    past bounds.toml's +-2 deg alpha band: the default's QP has no band (the safety set
    instead) and the payload stays put with alpha at 90 - 5.8 deg; the wind's onset swings the
    cables to ~10.7 deg (8.7 deg past the band, reported: max_violation), inside the model's
    range (controller.toml cable_angle_span_deg) but for its soft slack."""
    f = fly("hover", duration_s=20.0, disturbances={"wind_force_payload_n": (0.0, 0.2, 0.0)})
    b = load_bounds()
    excess = max(b.alpha_min_deg - f.alpha_deg.min(), f.alpha_deg.max() - b.alpha_max_deg, 0)
    steady = f.alpha_deg[f.last10()].mean(axis=0)
    print(f"mean offset {f.mean_offset_m * 1e3:.3f} mm, alpha excess {excess:.1f} deg, {steady}")
    assert f.completed
    assert f.mean_offset_m <= 2e-3
    assert abs(steady - (90.0 - math.degrees(math.atan2(0.2, 0.2 * 9.81)))).max() < 0.3
    assert 3.0 < excess < 10.0


def test_hover_with_heavier_quads_has_no_limit_cycle():
    """Quad mass x1.1: the least-norm target's beta sat 18 deg outside the band, and the hover
    cycled at 7 mm RMSE; the target inside the band hovers still (0.14 mm over 20 s)."""
    f = fly("hover", duration_s=20.0, plant={"quad_mass": (1.1, 1.1)})
    print(f"RMSE {f.rmse_last10_m * 1e3:.3f} mm, mean offset {f.mean_offset_m * 1e3:.3f} mm")
    assert f.completed
    assert f.rmse_last10_m <= 1e-3
