"""MPC solve time per tick, DAQP (condensed) vs piqp (sparse), on one closed loop (issue 14).

The default constrains the safety set (rows linearized each tick, flight/safety_rows.py;
their time is in the solve's); ``--preset held`` times the bands' QP.

The default controller config flies the paper start (payload at rest at the origin, spiral
r = 1 m, T = 20 s, climb 0.1 m/s, reference from (1, 0, 0): a 1 m step) against the paper
model (RK4 1 kHz), with the default solver's answer applied. Every tick the same QP
(state, reference, last input) is also solved by the other solver as configured (the order
alternates tick by tick: interleaved, so both see the same machine load) and by piqp at
tight tolerances (eps 1e-11, the reference answer). Times are ``ControlResult.solve_time_s``
(wall clock of the whole solve incl. the data update) and the thread CPU time of the call.

Then the same loop for horizons N = 5, 10, 20, 30, 50 (both solvers, interleaved), as a
table of solve time against N.

The last line is one JSON object: default_solver, median_ms, p99_ms (default solver),
piqp_median_ms, piqp_p99_ms, piqp_over_default (ratio of medians),
first_move_max_diff_rad_s (default solver vs tight piqp, max over ticks), and more.

    python bench/mpc_solve.py [--duration 30] [--horizons 5,10,20,30,50]
    python bench/mpc_solve.py --record tests/data/mpc_qps.npz   # the QPs the tests replay
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.machine import cpu_model  # noqa: E402
from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.mpc import MpcController
from flight.offline import fly
from flight.safety_rows import SafetyRows
from ground.trajectories import Spiral

TIGHT_EPS = 1e-11  # piqp tolerances of the reference answer


def tight_piqp(cfg):
    """``cfg`` solved by piqp alone at tolerances far below the answers' differences."""
    settings = dataclasses.replace(
        cfg.piqp,
        eps_abs=TIGHT_EPS,
        eps_rel=TIGHT_EPS / 10,
        eps_duality_gap_abs=TIGHT_EPS,
        eps_duality_gap_rel=TIGHT_EPS / 10,
        max_iter=500,
    )
    return dataclasses.replace(cfg, solver="piqp", piqp=settings)


class Interleaved(MpcController):
    """Flies ``cfg.solver``; every tick also solves the same QP with the ``others``
    (name -> MpcController), alternating the order, and keeps every result."""

    def __init__(self, dm, cfg, u_min, u_max, others: dict[str, MpcController], safety=None):
        super().__init__(dm, cfg, u_min, u_max, safety)
        self.others = others
        self.ticks: list[dict] = []  # per tick: name -> (ControlResult, thread CPU s)
        self.qps: list[tuple] = []  # per tick: (x, x_ref, u_prev)

    def solve(self, x, x_ref, u_prev, **kwargs):
        self.qps.append((np.array(x, float), np.array(x_ref, float), np.array(u_prev, float)))
        names = [self.solver, *self.others]
        if len(self.ticks) % 2:
            names = names[1:] + names[:1]
        tick = {}
        for name in names:
            solve = super().solve if name == self.solver else self.others[name].solve
            t0 = time.thread_time()
            result = solve(x, x_ref, u_prev, **kwargs)
            tick[name] = (result, time.thread_time() - t0)
        self.ticks.append(tick)
        return tick[self.solver][0]


def closed_loop(vehicle, dm, cfg, dt_s, duration_s):
    """Fly the step-start spiral with ``cfg``; both solvers and tight piqp every tick."""
    other = "piqp" if cfg.solver == "daqp" else "daqp"
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    # the default's safety-set rows (controller.toml [safety]); the presets' bands otherwise
    rows = SafetyRows(dm, vehicle, cfg.safety) if cfg.safety.enabled else None
    others = {
        other: MpcController(dm, dataclasses.replace(cfg, solver=other), lo, hi, rows),
        "tight": MpcController(dm, tight_piqp(cfg), lo, hi, rows),
    }
    mpc = Interleaved(dm, cfg, lo, hi, others, rows)
    x0 = dm.trim.x.copy()
    x0[:6] = 0.0
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1, duration_s=duration_s)
    log = fly(PaperModel(vehicle), mpc, x0, traj.sample, duration_s, dt_s, dm.trim.x, dm.trim.u)
    return mpc, log


def stats(mpc, name):
    """Solve time (ms) and agreement with tight piqp of one solver over the loop."""
    wall = np.array([t[name][0].solve_time_s for t in mpc.ticks]) * 1e3
    cpu = np.array([t[name][1] for t in mpc.ticks]) * 1e3
    tight = [t["tight"][0] for t in mpc.ticks]
    mine = [t[name][0] for t in mpc.ticks]
    first = np.array([np.abs(a.u - b.u).max() for a, b in zip(mine, tight, strict=True)])
    plan = np.array(
        [
            np.abs(a.predicted_states - b.predicted_states).max()
            for a, b in zip(mine, tight, strict=True)
        ]
    )
    return {
        "median_ms": float(np.median(wall)),
        "p99_ms": float(np.percentile(wall, 99)),
        "max_ms": float(wall.max()),
        "cpu_median_ms": float(np.median(cpu)),
        "cpu_p99_ms": float(np.percentile(cpu, 99)),
        "iterations_median": float(np.median([r.iterations for r in mine])),
        "iterations_max": int(max(r.iterations for r in mine)),
        "first_move_max_diff_rad_s": float(first.max()),
        "plan_states_max_diff": float(plan.max()),
        "fallbacks": int(sum(r.fallback for r in mine)),
        "piqp_answered": int(sum(r.solver_fallback for r in mine)),
    }


def record(mpc, path):
    """Save the loop's QPs (x, x_ref, u_prev per tick) for tests/test_mpc_agreement.py: the
    step transient (first 25 ticks) and every 5th tick after."""
    keep = [k for k in range(len(mpc.qps)) if k < 25 or k % 5 == 0]
    x, x_ref, u_prev = (np.array([mpc.qps[k][i] for k in keep]) for i in range(3))
    np.savez_compressed(path, tick=np.array(keep), x=x, x_ref=x_ref, u_prev=u_prev)
    print(f"recorded {len(keep)} QPs to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default=None, help="controller.toml preset")
    parser.add_argument("--duration", type=float, default=30.0, help="flight length, s")
    parser.add_argument("--horizons", default="5,10,20,30,50", help="N of the table, '' = none")
    parser.add_argument("--record", default=None, help="write the QPs to this .npz")
    parser.add_argument("--solver", choices=("daqp", "piqp"), help="fly this one (default: config)")
    args = parser.parse_args()

    vehicle = load_vehicle()
    cfg = load_controller_config(preset=args.preset)
    if args.solver:
        cfg = dataclasses.replace(cfg, solver=args.solver)
    dt_s = load_timing().control_period_s
    dm = discrete_model(vehicle, dt_s)
    default, other = cfg.solver, "piqp" if cfg.solver == "daqp" else "daqp"
    load_before = os.getloadavg()
    wall = time.perf_counter()
    mpc, log = closed_loop(vehicle, dm, cfg, dt_s, args.duration)
    wall = time.perf_counter() - wall
    if args.record:
        record(mpc, args.record)
    res = {name: stats(mpc, name) for name in (default, other, "tight")}
    cpu_name = cpu_model()
    print(f"machine: {cpu_name}, {os.cpu_count()} cores; load {load_before}")
    print(f"preset: {args.preset or 'default'}  default solver: {default}  QP: {mpc.qp_size}")
    print(f"ticks: {len(mpc.ticks)}  diverged_at_s: {log.diverged_at_s}  wall {wall:.1f} s")
    print("solver | median ms | p99 ms | max ms | CPU median/p99 ms | iters med/max | "
          "first move vs tight, rad/s | plan states vs tight | fallbacks | piqp answered")  # fmt: skip
    for name, s in res.items():
        print(
            f"{name} | {s['median_ms']:.3f} | {s['p99_ms']:.3f} | {s['max_ms']:.3f} | "
            f"{s['cpu_median_ms']:.3f}/{s['cpu_p99_ms']:.3f} | "
            f"{s['iterations_median']:.0f}/{s['iterations_max']} | "
            f"{s['first_move_max_diff_rad_s']:.2e} | {s['plan_states_max_diff']:.2e} | "
            f"{s['fallbacks']} | {s['piqp_answered']}"
        )

    table = []
    for N in [int(v) for v in args.horizons.split(",") if v]:
        cfg_n = dataclasses.replace(cfg, horizon=N)
        mpc_n, log_n = closed_loop(vehicle, dm, cfg_n, dt_s, args.duration)
        row = {"N": N, "ticks": len(mpc_n.ticks), "diverged_at_s": log_n.diverged_at_s}
        for name in ("daqp", "piqp"):
            s = stats(mpc_n, name)
            row[name] = {k: s[k] for k in ("median_ms", "p99_ms", "first_move_max_diff_rad_s")}
            row[name]["fallbacks"] = s["fallbacks"] + s["piqp_answered"]
        table.append(row)
    if table:
        print("N | DAQP median / p99 ms | piqp median / p99 ms | piqp/DAQP median | "
              "first move vs tight DAQP / piqp, rad/s | fallbacks DAQP / piqp | ticks")  # fmt: skip
        for row in table:
            d, p = row["daqp"], row["piqp"]
            print(
                f"{row['N']} | {d['median_ms']:.3f} / {d['p99_ms']:.3f} | "
                f"{p['median_ms']:.3f} / {p['p99_ms']:.3f} | "
                f"{p['median_ms'] / d['median_ms']:.1f}x | "
                f"{d['first_move_max_diff_rad_s']:.1e} / {p['first_move_max_diff_rad_s']:.1e} | "
                f"{d['fallbacks']} / {p['fallbacks']} | {row['ticks']}"
                + (f" (diverged {row['diverged_at_s']:.1f} s)" if row["diverged_at_s"] else "")
            )

    d, p = res[default], res["piqp"]
    print(
        json.dumps(
            {
                "default_solver": default,
                "median_ms": round(d["median_ms"], 4),
                "p99_ms": round(d["p99_ms"], 4),
                "piqp_median_ms": round(p["median_ms"], 4),
                "piqp_p99_ms": round(p["p99_ms"], 4),
                "piqp_over_default": round(p["median_ms"] / d["median_ms"], 1),
                "first_move_max_diff_rad_s": d["first_move_max_diff_rad_s"],
                "piqp_first_move_max_diff_rad_s": p["first_move_max_diff_rad_s"],
                "plan_states_max_diff": d["plan_states_max_diff"],
                "default_fallbacks": d["fallbacks"],
                "piqp_answered_for_daqp": res["daqp"]["piqp_answered"],
                "ticks": len(mpc.ticks),
                "diverged_at_s": log.diverged_at_s,
                "horizon_table": table,
                "machine": cpu_name,
                "load_before": load_before,
                "load_after": os.getloadavg(),
                "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            }
        )
    )


if __name__ == "__main__":
    main()
