"""``tandem-gcs compare`` end to end (issue 6 acceptance 4): four lockstep flights, each in a
fresh stack on private ports. Shortened where the acceptance allows: the step-start spiral flies
6 s (LQR diverges within 0.34 s; MPC's step transient is over by then), the figure-eight one
full period, 20 s (the reference reaches x = -1 m at 15 s, which is where LQR crosses the bound).
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

from common.bounds import load_bounds
from flight.config import load_controller_config
from ground.limits import load_limits
from tests.sil import BIN, make_config_dir


def test_compare_mpc_holds_the_bounds_where_lqr_fails(tmp_path):
    cfg = make_config_dir(tmp_path)
    out = tmp_path / "cmp"
    result = subprocess.run(
        [str(BIN / "tandem-gcs"), "compare", "--config", str(cfg), "--out", str(out)]
        + ["--spiral-duration", "6", "--figure8-duration", "20"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    runs = {
        (s["trajectory"], s["controller"]): s
        for s in json.loads((out / "summaries.json").read_text())
    }
    assert set(runs) == {(t, c) for t in ("spiral", "figure8") for c in ("mpc", "lqr")}
    b = load_bounds(cfg)

    spiral, figure8 = runs[("spiral", "mpc")], runs[("figure8", "mpc")]
    assert spiral["result"] == "completed" and spiral["ticks"] == 30
    assert figure8["result"] == "completed" and figure8["ticks"] == 100
    # x_P >= -0.5 m is hard: figure-eight within 1 mm, the 1 m step transient within 2 mm.
    # The default MPC constrains the safety set, not the paper's bands (controller.toml
    # [safety]): its cables stay within the soft cable-angle span about trim (the linear
    # model's range; the step transient a little past it), and limits.toml judges the safety
    # set, which both flights keep (their "completed" above)
    span = load_controller_config(cfg).safety.cable_angle_span_deg
    limits = load_limits(cfg)
    assert figure8["max_violation"]["x_m"] <= 1e-3
    assert figure8["max_violation"]["alpha_deg"] <= span - (b.alpha_max_deg - 90.0) + 0.5
    assert spiral["max_violation"]["x_m"] <= 2e-3
    assert spiral["max_violation"]["alpha_deg"] <= span
    for s in (spiral, figure8):
        assert s["broke"] is None
        assert s["safety"]["min_quad_separation_m"] >= limits.quad_separation_min_m
        assert s["safety"]["min_cable_tension_n"] >= limits.cable_tension_min_n
        assert s["safety"]["max_tilt_deg"] <= limits.tilt_max_deg
    for s in (spiral, figure8):
        assert b.payload_x_min_m < 0 and 0 <= s["rotor_min_rad_s"] <= s["rotor_max_rad_s"] <= 700

    lqr_spiral, lqr_figure8 = runs[("spiral", "lqr")], runs[("figure8", "lqr")]
    assert lqr_spiral["result"] == "diverged" and lqr_spiral["diverged_at_s"] < 1.0
    assert lqr_figure8["max_violation"]["x_m"] >= 0.3  # prototype: 0.5 m past x_P >= -0.5

    table = (out / "comparison.md").read_text()
    rows = [
        line
        for line in table.splitlines()
        if re.match(r"\| (spiral|figure8) \| (MPC|LQR) \|", line)
    ]
    assert len(rows) == 4
    assert "| min quad separation (m) | min cable tension (N) | max tilt (deg) |" in table
    for traj in ("spiral", "figure8"):
        for fig in ("path3d", "payload_position", "cable_angles", "rotors_quad1", "euler"):
            png = out / f"{traj}_{fig}.png"
            assert png.read_bytes()[:4] == b"\x89PNG" and f"]({png.name})" in table
    for s in runs.values():
        assert Path(s["recording"]).is_file()
