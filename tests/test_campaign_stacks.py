"""``tandem-gcs campaign`` end to end (issue 16 acceptance 5): real stacks, one fresh stack per
case on private loopback ports, lockstep. One four-case campaign (MPC and LQR on two payload
masses; 4 s spirals of 5 cm radius, blended in over 2 s) flies once with ``--jobs 2`` (module
fixture); its rows are checked against single ``tandem-gcs up`` + ``fly`` runs built from
two of the rows alone, against two of its cases flown on a Dask LocalCluster (real scheduler
and two worker processes on loopback), and a resumed, extended campaign (a diverging case and a
stack that cannot start) reuses them.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ground.campaign.config import write_config_texts
from ground.flight_result import FlightSummary
from messages.config import ensure_local_keyring
from tests.sil import BIN, gcs, make_config_dir, stack_env, summary_of, wait_heard

pytestmark = pytest.mark.slow

# Everything a lockstep flight determines (solve and wall times are measurements, not results).
SAME = (
    "controller",
    "trajectory",
    "result",
    "reason",
    "diverged_at_s",
    "rmse_m",
    "rmse_clipped_m",
    "rmse_clipped_last10_m",
    "max_violation_x_m",
    "max_violation_alpha_deg",
    "max_violation_beta_deg",
    "rotor_min_rad_s",
    "rotor_max_rad_s",
    "rotor_step_max_rad_s",
    "ticks",
    "sim_s",
)
CAMPAIGN = """
[campaign]
name = "four"
start_timeout_s = 180
wall_timeout_s = 180

[axes]
controller = ["mpc", "lqr"]
"plant.payload_mass" = [1.0, 1.2]

[fixed]
trajectory = "short_spiral"

[trajectories.short_spiral]
kind = "spiral"
radius = 0.05
duration = 4.0
blend = 2.0
"""
# The same four cases as a list, plus LQR from the paper's step start (diverges within 0.34 s)
# and a case whose simulator refuses its config (physics_rate_hz must be >= 1).
EXTENDED = """
[campaign]
name = "four"
start_timeout_s = 180
wall_timeout_s = 180

[trajectories.short_spiral]
kind = "spiral"
radius = 0.05
duration = 4.0
blend = 2.0

[trajectories.step_spiral]
kind = "spiral"
duration = 4.0
blend = 0.0
"""
for ctrl in ("mpc", "lqr"):
    for mass in ("1.0", "1.2"):
        EXTENDED += (
            f'[[cases]]\ncontroller = "{ctrl}"\n"plant.payload_mass" = {mass}\n'
            'trajectory = "short_spiral"\n'
        )
# Two of the four cases (one per controller, one per mass), listed: the Dask run flies these.
TWO = EXTENDED.split("[[cases]]")[0] + "".join(
    f'[[cases]]\ncontroller = "{ctrl}"\n"plant.payload_mass" = {mass}\ntrajectory = "short_spiral"\n'
    for ctrl, mass in (("mpc", "1.0"), ("lqr", "1.2"))
)
EXTENDED += '[[cases]]\ncontroller = "lqr"\ntrajectory = "step_spiral"\n'
EXTENDED += '[[cases]]\n"sim.toml:physics.physics_rate_hz" = 0\ntrajectory = "short_spiral"\n'


def campaign(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "tandem-gcs"), "campaign", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        env=stack_env(),
    )


def rows_of(out: Path) -> dict[str, dict]:
    return {r["case_id"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The four-case campaign flown with --jobs 2: (tmp dir, base config, campaign file, out)."""
    tmp = tmp_path_factory.mktemp("campaign")
    base = make_config_dir(tmp)
    path = tmp / "four.toml"
    path.write_text(CAMPAIGN)
    out = tmp / "out"
    result = campaign(str(path), "--config", str(base), "--out", str(out), "--jobs", "2", cwd=tmp)
    assert result.returncode == 0, result.stderr[-3000:]
    return tmp, base, path, out, result


def test_four_cases_with_two_jobs_give_one_row_each(flown):
    tmp, base, path, out, result = flown
    rows = rows_of(out)
    assert len(rows) == 4
    axes = sorted((r["axis.controller"], r["axis.plant.payload_mass"]) for r in rows.values())
    assert axes == [("lqr", 1.0), ("lqr", 1.2), ("mpc", 1.0), ("mpc", 1.2)]
    for r in rows.values():  # every case flew to its end (within its limits or not)
        assert r["result"] in ("completed", "degraded"), r["reason"]
        assert r["axis.controller"] == "lqr" or r["result"] == "completed", r.get("limit")
        assert r["controller"] == r["axis.controller"]  # the case's config chose the law
        assert r["ticks"] == 20 and Path(r["recording"]).stat().st_size > 10_000
        spec = json.loads(r["case_json"])
        assert spec["overrides"] == {
            "sim.toml": {"plant.payload_mass": r["axis.plant.payload_mass"]}
        }
    # a heavier payload changes the flight: the plant factor reached the simulator
    by = {(r["axis.controller"], r["axis.plant.payload_mass"]): r for r in rows.values()}
    assert by[("mpc", 1.0)]["rmse_m"] != by[("mpc", 1.2)]["rmse_m"]
    assert "4/4 done" in result.stderr and "(0 errors)" in result.stderr
    assert (out / "results.csv").read_text().count("\n") == 5
    report = (out / "report.md").read_text()
    assert "| mpc | 2 | 2 | 100% |" in report and (out / "heatmap.png").is_file()
    assert "4 cases in" in report and "cases/h" in report and "% flying" in report
    assert "4 on warm stacks" in report  # two workers, each its own stack for two cases
    assert {r["stack"] for r in rows.values()} == {"warm"}
    assert "rotor_min_rad_s" in (out / "results.csv").read_text().splitlines()[0]


def _single_fly(row: dict, where: Path) -> dict:
    """``tandem-gcs up`` + ``tandem-gcs fly`` on the config carried by the row alone."""
    cfg = write_config_texts(json.loads(row["config_json"]), where / "config")
    ensure_local_keyring(cfg, env={})  # before the first ping (up would create it too)
    up = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--start-timeout", "180"]
        + ["--log-dir", str(where / "logs"), "--no-mavlink"],  # side by side: no shared UDP port
        cwd=where,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=stack_env(),
    )
    try:
        heard = wait_heard(cfg, ("sim", "fc", "recorder"), 180)
        assert heard, f"not every node heard (up exit {up.poll()})"
        fly = gcs(cfg, *json.loads(row["fly_args"]), "--json", timeout=240)
        assert fly.returncode in (0, 1), fly.stderr + "".join(
            f"\n{log.name}: {log.read_text()}" for log in sorted((where / "logs").glob("*.log"))
        )
        return FlightSummary.from_json(summary_of(fly)).to_row()
    finally:
        up.send_signal(signal.SIGTERM)
        up.communicate(timeout=60)


def test_rows_equal_single_fly_runs_from_the_rows_alone(flown):
    """Two of the four rows (each controller once, each payload mass once) flown again."""
    tmp, base, path, out, _ = flown
    picked = {("mpc", 1.2), ("lqr", 1.0)}
    rows = [
        r
        for r in rows_of(out).values()
        if (r["axis.controller"], r["axis.plant.payload_mass"]) in picked
    ]
    assert len(rows) == 2
    with ThreadPoolExecutor(2) as pool:
        singles = list(pool.map(lambda r: _single_fly(r, tmp / f"single-{r['case_id']}"), rows))
    for row, single in zip(rows, singles, strict=True):
        assert {k: row[k] for k in SAME} == {k: single[k] for k in SAME}, row["case_id"]


def test_same_rows_on_a_dask_cluster(flown):
    from distributed import LocalCluster

    tmp, base, path, out, _ = flown
    dask_out = tmp / "dask-out"
    two = tmp / "two.toml"
    two.write_text(TWO)
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        memory_limit=0,
    ) as cluster:
        result = campaign(
            str(two), "--config", str(base), "--out", str(dask_out),
            "--scheduler", cluster.scheduler_address, cwd=tmp,
        )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    local, remote = rows_of(out), rows_of(dask_out)
    assert len(remote) == 2 and set(remote) <= set(local)  # the same cases, the same ids
    for case_id, row in remote.items():
        assert {k: row[k] for k in SAME} == {k: local[case_id][k] for k in SAME}
        # no --store: the worker's recording came back into --out
        rec = Path(row["recording"])
        assert rec.parent == (dask_out / "recordings").resolve() and rec.stat().st_size > 10_000


def test_resume_skips_finished_cases_and_failures_are_rows(flown):
    tmp, base, path, out, _ = flown
    resumed = tmp / "resumed"
    resumed.mkdir()
    shutil.copy(out / "results.parquet", resumed / "results.parquet")
    before = rows_of(resumed)
    extended = tmp / "extended.toml"
    extended.write_text(EXTENDED)
    result = campaign(str(extended), "--config", str(base), "--out", str(resumed), cwd=tmp)
    assert result.returncode == 1, result.stderr[-3000:]  # one case could not fly
    assert "6 cases, 4 already in" in result.stderr and "2 to fly" in result.stderr
    rows = rows_of(resumed)
    assert len(rows) == 6
    for case_id, row in before.items():  # finished rows are kept as they were, not re-flown
        assert rows[case_id]["started_utc"] == row["started_utc"]
        assert rows[case_id]["case_wall_s"] == row["case_wall_s"]
    new = [r for k, r in rows.items() if k not in before]
    diverged = next(r for r in new if r["result"] == "diverged")
    assert diverged["controller"] == "lqr" and 0 < diverged["diverged_at_s"] < 1.0
    assert "tilt" in diverged["reason"] or "beta" in diverged["reason"]
    failed = next(r for r in new if r["result"] == "error")
    assert failed["reason"].startswith("stack failed to start: tandem-sim exited with code 2")
    assert "physics_rate_hz" in failed["reason"]
    assert failed["case_json"] and json.loads(failed["config_json"])["sim.toml"]
    # the report lists both with their reasons; a dry run shows the error case as still to fly
    assert "physics_rate_hz" in (resumed / "report.md").read_text()
    dry = campaign(
        str(extended), "--config", str(base), "--out", str(resumed), "--dry-run", cwd=tmp
    )
    assert dry.returncode == 0
    assert dry.stdout.count("  done  ") == 5 and dry.stdout.count("  todo  ") == 1
