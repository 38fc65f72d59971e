"""Campaign throughput: a matrix of 30 s lockstep flights (the paper preset on the paper's
figure-eight, one seed and payload mass per case) flown by ``tandem-gcs campaign --jobs N`` with warm stacks (one stack
per worker, reset between cases) and with a fresh stack per case; the same matrix's rows
compared between the two; the default controller's rate on warm stacks beside it; and how
long ``tandem-gcs up`` takes until every node's heartbeat is heard.

    python bench/campaign_rate.py [--cases 40] [--jobs 2] [--duration 30] [--default-cases 8]
                                  [--stacks warm,fresh] [--up-runs 3] [--dask]

Per mode: ``overhead_per_case_s`` = mean over cases of the worker's time per case beyond its
flight (``case_wall_s - wall_s``; a warm stack's first case also starts the stack),
``overhead_after_first_s`` the same over the warm cases after their stack's first,
``cases_per_hour`` = cases / campaign wall time x 3600,
``flying_share`` = sum of the flights' wall time / (campaign wall x jobs). The last line is one
JSON object (the figures of docs/BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.machine import cpu_model  # noqa: E402
from common.config import default_config_dir  # noqa: E402
from ground.campaign.config import config_texts, write_config_texts  # noqa: E402
from ground.campaign.flight import alive, open_session  # noqa: E402
from ground.campaign.rows import measured_column  # noqa: E402
from messages.config import ensure_local_keyring  # noqa: E402

BIN = Path(sys.executable).parent
NODES = ("sim", "fc", "recorder")


def matrix(name: str, cases: int, duration_s: float, preset: str) -> str:
    """A campaign file: ``cases`` rows (seed i, payload mass 1.0..1.05 kg), the paper's
    figure-eight blended in over 5 s: flights that last ``duration_s`` (the paper preset
    diverges on the blended spiral at 6-8 s, and on this figure-eight at payload mass 0.9,
    0.95 and 1.1 kg: the 0.9..1.1 kg matrix before 2026-12-24 flew 17.96 s on average)."""
    text = f"""[campaign]
name = "{name}"
start_timeout_s = 180
wall_timeout_s = 300

[fixed]
preset = "{preset}"
trajectory = "figure8_blended"

[trajectories.figure8_blended]
kind = "figure8"
size = 1.0
period = 20.0
duration = {duration_s}
blend = 5.0
"""
    for i in range(cases):
        mass = 1.0 + 0.05 * (i % 5) / 4
        text += f'\n[[cases]]\nseed = {i}\n"plant.payload_mass" = {mass!r}\n'
    return text


def fly(
    path: Path, out: Path, jobs: int, stack: str, config: Path, scheduler: str | None = None
) -> tuple[float, list[dict]]:
    """One campaign run, on ``jobs`` local jobs or a Dask ``scheduler``: (wall s, rows)."""
    where = ["--scheduler", scheduler] if scheduler else ["--jobs", str(jobs)]
    t0 = time.monotonic()
    result = subprocess.run(
        [str(BIN / "tandem-gcs"), "campaign", str(path), "--out", str(out), *where]
        + ["--config", str(config), "--stack", stack, "--no-report"],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    wall = time.monotonic() - t0
    if result.returncode != 0:
        errors = []
        if (out / "results.parquet").exists():  # which cases could not fly, and why
            rows = pq.read_table(out / "results.parquet").to_pylist()
            errors = [
                f"{r['case_id']} ({r.get('stack')}): {r.get('reason')} [{r.get('stack_note')}]"
                for r in rows
                if r.get("result") == "error"
            ]
        raise SystemExit(
            f"campaign ({stack}) exit {result.returncode}: {result.stderr[-1500:]}\n"
            + "\n".join(errors)
        )
    return wall, pq.read_table(out / "results.parquet").to_pylist()


def figures(wall: float, rows: list[dict], jobs: int) -> dict:
    n = len(rows)
    flight = sum(r["wall_s"] for r in rows)
    over = [r["case_wall_s"] - r["wall_s"] for r in rows]
    later = [  # warm cases after their stack's first (that one also starts the stack)
        r["case_wall_s"] - r["wall_s"]
        for r in rows
        if r.get("stack") == "warm" and not r.get("stack_up_s")
    ]
    resets = [r["reset_s"] for r in rows if r.get("stack") == "warm" and not r.get("stack_up_s")]
    ups = [r["stack_up_s"] for r in rows if r.get("stack_up_s")]
    return {
        "cases": n,
        "campaign_wall_s": round(wall, 2),
        "overhead_per_case_s": round(sum(over) / n, 3),
        "overhead_max_s": round(max(over), 3),
        "overhead_after_first_s": round(sum(later) / len(later), 3) if later else None,
        "flight_wall_mean_s": round(flight / n, 3),
        "cases_per_hour": round(n / wall * 3600),
        "flying_share": round(flight / (wall * jobs), 3),
        "stacks": {s: sum(r.get("stack") == s for r in rows) for s in ("warm", "fresh")},
        # how the flights ended (a diverged flight is shorter than the matrix's 30 s)
        "results": {
            k: sum(r.get("result") == k for r in rows)
            for k in sorted({r.get("result") for r in rows})
        },
        "sim_s_mean": round(sum(r.get("sim_s") or 0.0 for r in rows) / n, 2),
        # warm cases after a stack's first: the file collected and the case loaded, s
        "reset_mean_s": round(sum(resets) / len(resets), 3) if resets else None,
        "stack_up_mean_s": round(sum(ups) / len(ups), 3) if ups else None,
    }


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Every lockstep-determined column equal, case by case (ids equal)."""
    by = {r["case_id"]: r for r in b}
    if set(by) != {r["case_id"] for r in a}:
        return False
    for r in a:
        o = by[r["case_id"]]
        for key in set(r) | set(o):
            if not measured_column(key) and r.get(key) != o.get(key):
                print(f"differs: {r['case_id']} {key}: {r.get(key)!r} != {o.get(key)!r}")
                return False
    return True


def up_ready_s(config: Path, work: Path) -> float:
    """``tandem-gcs up`` start to every node's heartbeat heard, s."""
    cfg = write_config_texts(config_texts(config), work / "config")
    ensure_local_keyring(cfg, env={})
    env = {k: v for k, v in os.environ.items() if not k.startswith("TANDEM_")}
    with open_session(cfg) as session:
        t0 = time.monotonic()
        up = subprocess.Popen(
            [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--log-dir", str(work / "logs")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=work,  # recorder.toml's relative out_dir: the recordings stay in the bench's tmp
        )
        try:
            while not all(alive(session, n) for n in NODES):
                if up.poll() is not None or time.monotonic() - t0 > 180:
                    raise SystemExit(f"tandem-gcs up did not come up (exit {up.poll()})")
                time.sleep(0.02)
            return time.monotonic() - t0
        finally:
            up.send_signal(signal.SIGTERM)
            up.wait(timeout=60)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--duration", type=float, default=30.0, help="flight length, sim s")
    p.add_argument("--default-cases", type=int, default=8, help="default controller, warm")
    p.add_argument("--stacks", default="warm,fresh", help="which to fly: warm, fresh or both")
    p.add_argument("--up-runs", type=int, default=3)
    p.add_argument(
        "--dask",
        action="store_true",
        help="also the paper matrix, warm, on a --jobs-worker "
        "Dask LocalCluster (one thread per worker process)",
    )
    args = p.parse_args()
    config = default_config_dir()
    stacks = args.stacks.split(",")
    out: dict = {"date": time.strftime("%Y-%m-%d"), "cpu": cpu_model(), "jobs": args.jobs}
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="tandem-bench-") as tmp:
        root = Path(tmp)
        paper = root / "paper.toml"
        paper.write_text(matrix("rate_paper", args.cases, args.duration, "paper"))
        for stack in stacks:
            wall, rows[stack] = fly(paper, root / stack, args.jobs, stack, config)
            out[stack] = figures(wall, rows[stack], args.jobs)
            print(f"{stack}: {json.dumps(out[stack])}", flush=True)
        if args.dask:
            from distributed import LocalCluster

            with LocalCluster(
                n_workers=args.jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, memory_limit=0,
            ) as cluster:  # fmt: skip
                wall, drows = fly(
                    paper, root / "dask", args.jobs, "warm", config, cluster.scheduler_address
                )
            out["dask_warm"] = figures(wall, drows, args.jobs)
            print(f"dask, warm: {json.dumps(out['dask_warm'])}", flush=True)
        if args.default_cases and "warm" in stacks:
            default = root / "default.toml"
            default.write_text(matrix("rate_default", args.default_cases, args.duration, "default"))
            wall, drows = fly(default, root / "default", args.jobs, "warm", config)
            out["default_warm"] = figures(wall, drows, args.jobs)
            print(f"default controller, warm: {json.dumps(out['default_warm'])}", flush=True)
        ups = [up_ready_s(config, root / f"up{i}") for i in range(args.up_runs)]
    main_stack = "warm" if "warm" in stacks else stacks[0]
    out["overhead_per_case_s"] = out[main_stack]["overhead_per_case_s"]
    out["cases_per_hour"] = out[main_stack]["cases_per_hour"]
    if "default_warm" in out:
        out["cases_per_hour_default"] = out["default_warm"]["cases_per_hour"]
    out["rows_identical"] = (
        same_rows(rows["warm"], rows["fresh"]) if {"warm", "fresh"} <= set(rows) else None
    )
    out["up_ready_s"] = round(min(ups), 2) if ups else None
    out["up_ready_runs_s"] = [round(u, 2) for u in ups]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
