"""Issue 22's targets: tandem-fc flying on simulated sensors through its EKF, against the truth.

Each case is a fresh lockstep stack (tandem-sim + tandem-fc, real processes on private ports)
with timing.toml ``sensors = "simulated"`` and sim.toml ``[sensors]`` edited (seed, payload
marker, latency, a scheduled dropout); the flight is ``tandem-gcs fly ... --json`` (its
RMSE is the summary's, on the simulator's truth samples). A listening bus session records
every TANDEM_ESTIMATE and TANDEM_SIM_STATE of the flight: the estimation errors (RMS over the
flight after its first second, up to its end: the hold after it is not scored) and NEES come from the estimate against the truth at the same
sim time. The truth-fed reference flights (``sensors = "truth"``) are flown once each
(deterministic).

NEES: per coordinate group (payload position 3, cable angles 4, quad attitudes 6), the sum of
``(error / std)^2`` over the group (the covariance diagonal: the cross terms are not on the
wire), averaged over the three seeds at each time (Bar-Shalom's Monte Carlo NEES); the
target is its average over the flight inside the two-sided 95 % band of a chi-square with
``3 x dof`` degrees of freedom over 3.

Prints a table and ends with one JSON line: ``targets`` (name, figure, target,
``within``), ``cases`` and ``all_within_target``.

Usage: python bench/estimation.py [--seeds 1,2,3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from flight.estimator import state_of  # noqa: E402
from messages.state import decode_sim_state  # noqa: E402
from tests.sil import Node, Tap, gcs, make_config_dir, wait_heard  # noqa: E402

START_TIMEOUT_S = 60.0
SETTLE_S = 1.0  # s: estimation errors from here on (the filter's start is not scored)
PAYLOAD = [0, 2, 4]
CABLES = [6, 8, 16, 18]
ATTITUDES = [10, 12, 14, 20, 22, 24]
GROUPS = {"payload_pos": PAYLOAD, "cable_angles": CABLES, "attitudes": ATTITUDES}
DETERMINISTIC = (  # summary keys of the flight itself (the rest is wall-clock timing)
    "result",
    "rmse_clipped_last10_m",
    "rmse_clipped_m",
    "rmse_m",
    "mean_offset_last10_m",
    "max_violation",
    "safety",
    "rotor_min_rad_s",
    "rotor_max_rad_s",
    "truth_samples",
)


@dataclass(frozen=True)
class Case:
    name: str
    trajectory: str  # spiral, figure8
    step: bool = False  # the paper's 1 m step start (no blend)
    sensors: bool = True
    sim_edits: tuple = ()  # (regex, replacement) on sim.toml
    seeded: bool = True  # flown once per seed (else once)
    fly_args: tuple = field(default_factory=tuple)


def sensor_edits(seed: int, marker: bool = True, latency_s=None, dropout=None) -> tuple:
    edits = [(r"^seed = \d+", f"seed = {seed}")]
    if not marker:
        edits.append((r"^payload_marker = true", "payload_marker = false"))
    if latency_s is not None:
        edits.append((r"^latency_s = [0-9.e-]+", f"latency_s = {latency_s}"))
    if dropout is not None:
        edits.append((r"^dropouts = \[\]", f"dropouts = [[{dropout[0]}, {dropout[1]}]]"))
    return tuple(edits)


def fly(case: Case, work: Path) -> dict:
    """One flight on a fresh stack: the summary, the estimate-vs-truth record, the texts."""
    edits = {"sim.toml": list(case.sim_edits)} if case.sim_edits else {}
    cfg = make_config_dir(work, sensors="simulated" if case.sensors else "truth", **edits)
    logs = work / "logs"
    logs.mkdir()
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], logs)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], logs)
    tap = Tap(cfg, ["TANDEM_ESTIMATE", "TANDEM_SIM_STATE", "STATUSTEXT"])
    try:
        if not wait_heard(cfg, timeout=START_TIMEOUT_S):  # fly fails fast on a stack not up yet
            raise RuntimeError(f"{case.name}: sim or fc not heard ({logs})")
        argv = ["fly", case.trajectory, *(("--no-blend",) if case.step else ()), *case.fly_args]
        t0 = time.monotonic()
        result = gcs(cfg, *argv, "--json", "--timeout", str(START_TIMEOUT_S), timeout=600.0)
        wall = time.monotonic() - t0
        lines = [ln for ln in result.stdout.splitlines() if ln.strip()]
        summary = json.loads(lines[-1]) if lines else {"result": "no summary"}
        summary["exit_code"] = result.returncode
        if not lines:
            print(result.stderr[-1500:], file=sys.stderr, flush=True)
        time.sleep(0.3)  # the last estimates in flight
        estimates = {m.time_usec: m for m in tap.of("TANDEM_ESTIMATE")}
        truths = {}
        for m in tap.of("TANDEM_SIM_STATE"):
            if m.time_usec in estimates:
                s = decode_sim_state(m)
                truths[m.time_usec] = state_of(s)
        texts = [str(m.text) for m in tap.of("STATUSTEXT")]
        end_us = float(summary.get("sim_s") or 0.0) * 1e6  # the flight's, not the hold after it
        times = sorted(t for t in truths if SETTLE_S * 1e6 <= t <= end_us)
        err = np.array([np.array(estimates[t].x) - truths[t] for t in times]).reshape(-1, 26)
        std = np.array([estimates[t].std for t in times]).reshape(-1, 26)
        flags = [int(estimates[t].flags) for t in times]
        return dict(
            summary=summary,
            times=times,
            err=err,
            std=std,
            flags=flags,
            texts=texts,
            wall_s=wall,
            flight_wall_s=summary.get("wall_s"),
        )
    finally:
        tap.close()
        fc.stop()
        sim.stop()


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if len(a) else math.nan


def estimation_errors(run: dict) -> dict:
    e = run["err"]
    if not len(e):
        return {"payload_mm": math.nan, "cable_deg": math.nan, "attitude_deg": math.nan}
    payload = float(np.sqrt(np.mean(np.sum(e[:, PAYLOAD] ** 2, axis=1))))
    return {
        "payload_mm": payload * 1e3,
        "cable_deg": math.degrees(rms(e[:, CABLES])),
        "attitude_deg": math.degrees(rms(e[:, ATTITUDES])),
    }


def nees(runs: list[dict]) -> dict:
    """Per group: the flight average of the seeds' mean NEES, and its 95 % band."""
    common = sorted(set.intersection(*(set(r["times"]) for r in runs)))
    out = {}
    m = len(runs)
    for name, idx in GROUPS.items():
        per_time = []
        for t in common:
            total = 0.0
            for r in runs:
                i = r["times"].index(t)
                total += float(np.sum((r["err"][i, idx] / r["std"][i, idx]) ** 2))
            per_time.append(total / m)
        dof = m * len(idx)
        lo, hi = chi2.ppf(0.025, dof) / m, chi2.ppf(0.975, dof) / m
        mean = float(np.mean(per_time)) if per_time else math.nan
        out[name] = {"mean": mean, "band": [lo, hi], "within": bool(lo <= mean <= hi)}
    return out


def rmse(run: dict) -> float | None:
    v = run["summary"].get("rmse_clipped_last10_m")
    return None if v is None else float(v)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1,2,3")
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    root = Path(tempfile.mkdtemp(prefix="tandem-estimation-"))
    flights: dict[str, list[dict]] = {}
    n = 0

    def run(name: str, case: Case) -> dict:
        nonlocal n
        n += 1
        work = root / f"{n}-{name}"
        work.mkdir()
        r = fly(case, work)
        flights.setdefault(name, []).append(r)
        est = estimation_errors(r)
        rm = rmse(r)
        print(
            f"{name:28s} {str(r['summary'].get('result')):10s} rmse "
            f"{'-' if rm is None else f'{rm * 1e3:7.2f}'} mm  est payload "
            f"{est['payload_mm']:6.2f} mm cable {est['cable_deg']:5.2f} deg att "
            f"{est['attitude_deg']:5.3f} deg  ({r['wall_s']:.1f} s)",
            flush=True,
        )
        return r

    try:
        for traj, step in (("spiral", False), ("figure8", False), ("spiral", True)):
            label = ("step" if step else traj) + "_truth"
            run(label, Case(label, traj, step=step, sensors=False))
        for seed in seeds:
            run("spiral", Case("spiral", "spiral", sim_edits=sensor_edits(seed)))
            run("spiral_no_marker", Case("x", "spiral", sim_edits=sensor_edits(seed, marker=False)))
            run("figure8", Case("figure8", "figure8", sim_edits=sensor_edits(seed)))
            run("step", Case("step", "spiral", step=True, sim_edits=sensor_edits(seed)))
        run("spiral_repeat", Case("r", "spiral", sim_edits=sensor_edits(seeds[0])))
        run(
            "dropout_0.5s",
            Case("d", "spiral", sim_edits=sensor_edits(seeds[0], dropout=(15.0, 0.5))),
        )
        run("latency_20ms", Case("l", "spiral", sim_edits=sensor_edits(seeds[0], latency_s=0.02)))
    finally:
        shutil.rmtree(root, ignore_errors=True)

    targets = []

    def target(name, figure, limit, within=None):
        ok = within if within is not None else (figure is not None and figure <= limit)
        targets.append({"name": name, "figure": figure, "target": limit, "within": bool(ok)})

    spiral_est = [estimation_errors(r) for r in flights["spiral"]]
    nomark_est = [estimation_errors(r) for r in flights["spiral_no_marker"]]
    worst = lambda rows, k: max(r[k] for r in rows)  # noqa: E731
    target("payload_mm_marker", worst(spiral_est, "payload_mm"), 1.0)
    target("payload_mm_no_marker", worst(nomark_est, "payload_mm"), 10.0)
    target("cable_deg_marker", worst(spiral_est, "cable_deg"), 0.5)
    target("cable_deg_no_marker", worst(nomark_est, "cable_deg"), 1.5)
    target("attitude_deg", worst(spiral_est, "attitude_deg"), 0.3)
    consistency = nees(flights["spiral"])
    for group, v in consistency.items():
        target(f"nees_{group}", v["mean"], v["band"], within=v["within"])
    for name in ("spiral", "figure8", "step"):
        truth = rmse(flights[f"{name}_truth"][0])
        ratios = [
            (rmse(r) / truth) if (rmse(r) is not None and truth) else math.inf
            for r in flights[name]
        ]
        target(f"rmse_ratio_{name}", max(ratios), 1.25)
    for name, flag_text in (("dropout_0.5s", "no motion capture"), ("latency_20ms", None)):
        r = flights[name][0]
        done = r["summary"].get("result") == "completed" and r["summary"].get("within_limits", True)
        said = flag_text is None or any(flag_text in t for t in r["texts"])
        flagged = flag_text is None or any(f & 8 for f in r["flags"])
        target(f"{name}_completes", rmse(r), None, within=bool(done and said and flagged))
    a, b = flights["spiral"][0], flights["spiral_repeat"][0]
    same = (  # what the lockstep flight is (the truth's metrics, every estimate), not its timing
        all(a["summary"].get(k) == b["summary"].get(k) for k in DETERMINISTIC)
        and a["times"] == b["times"]
        and np.array_equal(a["err"], b["err"])
        and np.array_equal(a["std"], b["std"])
    )
    target("bit_identical_per_seed", None, None, within=same)
    cost = {
        "lockstep_flight_wall_s_sensors": flights["spiral"][0]["flight_wall_s"],
        "lockstep_flight_wall_s_truth": flights["spiral_truth"][0]["flight_wall_s"],
    }
    for t in targets:
        print(f"{t['name']:32s} {t['figure']!s:>24s}  target {t['target']!s:18s} "
              f"{'ok' if t['within'] else 'MISSED'}")  # fmt: skip
    cases = {
        k: [
            dict(estimation_errors(r), rmse_m=rmse(r), result=r["summary"].get("result")) for r in v
        ]
        for k, v in flights.items()
    }
    print(
        json.dumps(
            {
                "targets": targets,
                "nees": consistency,
                "cost": cost,
                "cases": cases,
                "all_within_target": all(t["within"] for t in targets),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
