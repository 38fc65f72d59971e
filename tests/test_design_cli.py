"""``tandem-fc design`` through a real subprocess."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.config import default_config_dir

EXE = Path(sys.executable).with_name("tandem-fc")


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    assert EXE.exists(), f"console script not installed next to {sys.executable}"
    return subprocess.run([str(EXE), *args], capture_output=True, text=True, timeout=timeout)


def parse_single_json_line(stdout: str) -> dict:
    lines = stdout.splitlines()
    assert len(lines) == 1, stdout
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def default_report():
    proc = run("design", "--json")
    assert proc.returncode == 0, proc.stderr
    return parse_single_json_line(proc.stdout)


def test_design_json_reports_trim_rank_radii_and_qp(default_report):
    r = default_report
    assert set(r) == {
        "trim",
        "ctrb_rank",
        "open_loop_spectral_radius",
        "lqr_spectral_radius",
        "qp",
    }
    t = r["trim"]
    assert set(t) == {"phi_deg", "theta_deg", "psi_deg", "rotor_speed_rad_s", "residual"}
    assert t["theta_deg"] == pytest.approx([-8.7462, 8.7462], abs=1e-4)
    assert t["phi_deg"] == pytest.approx([0, 0], abs=1e-9)
    assert t["psi_deg"] == pytest.approx([0, 0], abs=1e-9)
    assert t["rotor_speed_rad_s"] == pytest.approx([449.01] * 8, abs=0.01)
    assert t["residual"] < 1e-9
    assert r["ctrb_rank"] == 26
    assert r["open_loop_spectral_radius"] >= 1.0 - 1e-12
    assert r["lqr_spectral_radius"] < 1.0
    qp = r["qp"]
    assert set(qp) == {"variables", "equalities", "inequalities"}
    assert all(isinstance(v, int) for v in qp.values()) and qp["inequalities"] > 0
    # the default solver (DAQP) works on the condensed QP: the dynamics are substituted, so the
    # variables are the 8 rotor-speed moves of each of the N = 10 stages and no equality rows
    assert qp["variables"] == 8 * 10 and qp["equalities"] == 0


def test_paper_preset_drops_the_envelope_rows(default_report):
    proc = run("design", "--preset", "paper", "--json")
    assert proc.returncode == 0, proc.stderr
    paper = parse_single_json_line(proc.stdout)
    assert paper["trim"] == default_report["trim"]
    assert paper["ctrb_rank"] == 26
    assert paper["qp"]["inequalities"] < default_report["qp"]["inequalities"]
    assert paper["qp"]["variables"] <= default_report["qp"]["variables"]


def test_human_readable_output():
    proc = run("design")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "theta -8.7462 deg" in out and "theta +8.7462 deg" in out
    assert "449.010" in out and "controllability rank (A, B): 26 of 26" in out
    assert "QP size:" in out


@pytest.mark.parametrize(
    "args, needle",
    [
        (("design", "--config", "/nonexistent/tandem-config"), "config directory not found"),
        (("design", "--preset", "no-such-preset"), "no-such-preset"),
        (("design", "--bogus"), "unrecognized arguments"),
        ((), "required"),
    ],
)
def test_bad_arguments_exit_2_with_a_message_and_no_traceback(args, needle):
    proc = run(*args)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_invalid_config_file_names_file_and_field(tmp_path):
    for name in ("vehicle.toml", "controller.toml"):
        shutil.copy(default_config_dir() / name, tmp_path / name)
    text = (tmp_path / "vehicle.toml").read_text()
    (tmp_path / "vehicle.toml").write_text(text.replace("quad_mass = 0.55", "quad_mass = -1.0"))
    proc = run("design", "--config", str(tmp_path))
    assert proc.returncode == 2
    assert "vehicle.toml" in proc.stderr and "quad_mass" in proc.stderr
    assert "Traceback" not in proc.stderr
