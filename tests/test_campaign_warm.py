"""Warm campaign stacks (issue 27): one stack flies case after case, reset between them by
MAV_CMD_TANDEM_LOAD_CASE, and gives the rows a fresh stack per case gives, bit for bit.

One seven-case campaign, lockstep, warm with ``--jobs 1`` so that every case follows the one
before it on the same stack (fresh with ``--jobs 2``): MPC; LQR from the paper's step start
(diverges within 0.34 s); MPC on a heavier payload with a longer horizon and LQR on it (both
after the divergence); a case whose sim.toml the simulator refuses and one whose horizon the fc
refuses (the warm stack cannot load them: their rows come from fresh stacks); MPC on another
seed after those refusals. Flown warm and fresh, every column a lockstep flight determines must
be equal, case by case.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ground.campaign.rows import determined
from ground.report import load_flight
from tests.sil import BIN, make_config_dir, stack_env

pytestmark = pytest.mark.slow

CAMPAIGN = """
[campaign]
name = "warm"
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

[[cases]]
controller = "mpc"
trajectory = "short_spiral"

[[cases]]
controller = "lqr"
trajectory = "step_spiral"

[[cases]]
controller = "mpc"
"plant.payload_mass" = 1.2
"controller.toml:horizon" = 12
trajectory = "short_spiral"

[[cases]]
controller = "lqr"
"plant.payload_mass" = 1.2
trajectory = "short_spiral"

[[cases]]
"sim.toml:physics.physics_rate_hz" = 0
trajectory = "short_spiral"

[[cases]]
"controller.toml:horizon" = 200
trajectory = "short_spiral"

[[cases]]
controller = "mpc"
seed = 7
trajectory = "short_spiral"
"""


def _campaign(path: Path, base: Path, out: Path, stack: str, jobs: int) -> list[dict]:
    result = subprocess.run(
        [str(BIN / "tandem-gcs"), "campaign", str(path), "--config", str(base)]
        + ["--out", str(out), "--jobs", str(jobs), "--stack", stack, "--no-report"],
        cwd=path.parent,
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
        env=stack_env(),
    )
    assert result.returncode == 1, result.stderr[-3000:]  # the refused case could not fly
    assert "cases/h" in result.stderr and "flying" in result.stderr  # progress says both
    rows = sorted(pq.read_table(out / "results.parquet").to_pylist(), key=lambda r: r["index"])
    for r in rows:  # a config error names the case's file, under --out
        r["reason"] = r["reason"] and r["reason"].replace(str(out), "OUT")
    return rows


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("warm")
    base = make_config_dir(tmp)
    path = tmp / "warm.toml"
    path.write_text(CAMPAIGN)
    warm = _campaign(path, base, tmp / "warm", "warm", 1)  # one stack, case after case
    return warm, _campaign(path, base, tmp / "fresh", "fresh", 2)


def test_warm_rows_are_the_fresh_rows(both):
    warm, fresh = both
    assert [r["case_id"] for r in warm] == [r["case_id"] for r in fresh]
    assert [r["result"] for r in warm] == [
        "completed", "diverged", "completed", "completed", "error", "error", "completed",
    ], [(r["result"], r["stack"], r["reason"], r.get("stack_note")) for r in warm]  # fmt: skip
    for w, f in zip(warm, fresh, strict=True):
        assert determined(w) == determined(f), w["case_id"]
    # the plant, the law and the horizon reached the stack: those cases differ; the last (a
    # seed without noise) flies exactly as the first, after four cases on the same stack
    assert len({warm[i]["rmse_m"] for i in (0, 2, 3)}) == 3
    assert warm[6]["rmse_m"] == warm[0]["rmse_m"] and warm[6]["ticks"] == warm[0]["ticks"]


def test_one_stack_flew_every_case_it_could_take(both):
    warm, fresh = both
    assert {r["stack"] for r in fresh} == {"fresh"}
    stacks = [r["stack"] for r in warm]
    assert stacks == ["warm", "warm", "warm", "warm", "fresh", "fresh", "warm"]
    sim, fc = warm[4], warm[5]  # why the warm stack could not take them, and the fresh rows
    assert "tandem-sim did not load" in sim["stack_note"] and "physics_rate_hz" in sim["stack_note"]
    assert sim["reason"].startswith("stack failed to start: tandem-sim exited with code 2")
    assert "tandem-fc did not load" in fc["stack_note"] and "horizon" in fc["stack_note"]
    assert fc["reason"].startswith("stack failed to start: tandem-fc exited with code 2")
    assert warm[0]["stack_up_s"] > 0 and all(r["stack_up_s"] == 0 for r in warm[1:4])
    for r in warm:  # each case's own recording, where a fresh stack puts it
        if r["result"] != "error":
            assert Path(r["recording"]).name == f"{r['case_id']}.rrd"
            assert Path(r["recording"]).stat().st_size > 10_000
            # complete and the case's alone (merged in the background, closed at the next
            # case's reset): the file by itself gives the row's flight
            alone = load_flight(r["recording"]).summary.to_row()
            assert alone["result"] == r["result"]
            assert (alone["ticks"], alone["rmse_m"]) == (r["ticks"], r["rmse_m"])
