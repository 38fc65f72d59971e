"""Real-time factor of the lockstep 30 s spiral with every process running, and where a tick goes.

Per run, a fresh stack on private loopback ports, started as `tandem-gcs up` starts it:
tandem-sim, tandem-fc run and the recorder (`tandem-gcs record`, writing its .rrd) as
separate processes; `tandem-gcs fly spiral --no-blend --json` flies the paper's step-start
spiral (MPC, default config). Wall time is the flight's (`fly --json` `wall_s`, start command
to last tick); RTF = sim_s / wall_s.

Breakdown per tick (ms), along the lockstep critical path (state out of the sim -> fc ->
actuators back), medians over the ticks unless said:
  sim        the simulator's main thread CPU per tick (200 RK4 steps, encode, put), from
             /proc/PID/task/PID/stat over the fly command less its idle rate (measured over
             2 s before) times the command's time outside the flight
  fc_solve   the MPC solve (TANDEM_CONTROLLER_STATUS solve_time, p50)
  fc_other   the rest of the fc's state-to-command time (status latency p50 minus the solve:
             queue wake-up, decode, estimator, reference, actuator encode + put)
  bus        the flight's wall per tick minus sim and fc: the hops sim -> fc and fc -> sim
             (Zenoh, decode in the receiving process, thread wake-ups) and any wait for a core
  recorder   the recorder's CPU per tick, all threads, idle-corrected as sim (it runs beside
             the loop and competes with it for the two cores)
The last line is one JSON object with median_rtf, breakdown_ms and process_cpu_ms (each node's
whole-process CPU per tick, all threads, idle-corrected as sim; medians over runs). These CPU
figures cover the whole fly command's window (mission upload and the recorder's file opening
included), divided by the flight's ticks.

    python bench/sil_rtf.py [--runs 15] [--no-recorder] [--preset paper] [--sensors simulated]

``--sensors`` sets timing.toml's ``sensors`` (default: as shipped): ``simulated`` flies the fc on
the sensor models through its EKF (issue 22's cost).

The default stack's lockstep exchanges a state and a rotor command every actuator period
(timing.toml, 10 ms: the fc's inner loop), 20 per tick; ``--preset paper`` (or ``held``) holds
each tick's command for the whole period, one exchange per tick.

A flight lasts ~0.5 s of wall time and single runs spread widely on a 2-core VM (43-88x on an
idle machine, docs/BENCHMARKS.md), so the median wants many runs: 15 by default (~3.5 min).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import cpu_model, process_cpu_s  # noqa: E402
from common.timing import load_timing  # noqa: E402
from tests.sil import Node, gcs, make_config_dir, summary_of  # noqa: E402

IDLE_S = 2.0  # s, idle CPU rate measured over this before the flight


def sample_cpu(nodes: dict) -> dict:
    """CPU seconds now: the sim's main thread ("sim") and every node's whole process."""
    cpu = {f"{name}_process": process_cpu_s(node.proc.pid) for name, node in nodes.items()}
    cpu["sim"] = process_cpu_s(nodes["sim"].proc.pid, main_thread=True)
    return cpu


def fly_once(tmp: Path, recorder: bool, preset: str | None = None, sensors: str = "truth") -> dict:
    """One flight on a fresh stack (sim and fc with ``preset``, if given; timing.toml
    ``sensors``): the fly summary plus CPU seconds per process."""
    cfg = make_config_dir(tmp, sensors=sensors)
    preset_args = ["--preset", preset] if preset else []
    nodes = {
        "sim": Node("sim", ["tandem-sim", "--config", str(cfg), *preset_args], tmp),
        "fc": Node("fc", ["tandem-fc", "run", "--config", str(cfg), *preset_args], tmp),
    }
    if recorder:
        nodes["recorder"] = Node(
            "recorder", ["tandem-recorder", "--config", str(cfg), "--out", str(tmp)], tmp
        )
    try:
        for name in nodes:
            ping = gcs(cfg, "ping", "--node", name, "--timeout", "60")
            if ping.returncode != 0:
                raise RuntimeError(f"{name} not heard:\n{nodes[name].log()}")
        idle0 = sample_cpu(nodes)
        time.sleep(IDLE_S)
        before = sample_cpu(nodes)
        t0 = time.monotonic()
        fly = gcs(cfg, "fly", "spiral", "--no-blend", "--json")
        command_s = time.monotonic() - t0
        after = sample_cpu(nodes)
        if fly.returncode != 0 and not fly.stdout.strip():  # no summary: say why, go on
            tail = fly.stderr.strip().splitlines()[-1:] or ["?"]
            return {"result": f"no flight (exit {fly.returncode}): {tail[0]}"}
        summary = summary_of(fly)
    finally:
        for node in nodes.values():
            node.stop(timeout=30)
    # the fly command also spends time outside the flight (start-up, arming, the end):
    # take the nodes' idle CPU rate over that time off
    outside_s = max(command_s - summary["wall_s"], 0.0)
    summary["cpu_s"] = {
        name: after[name] - before[name] - (before[name] - idle0[name]) / IDLE_S * outside_s
        for name in after
    }
    return summary


def breakdown(summary: dict) -> dict:
    """Per-tick milliseconds of one flight (see the module docstring)."""
    ticks = summary["ticks"]
    cpu = {k: v * 1e3 / ticks for k, v in summary["cpu_s"].items()}
    solve = summary["solve_ms"]["p50"]
    fc = summary["latency_ms"]["p50"]
    wall = summary["wall_s"] * 1e3 / ticks
    return {
        "sim": cpu["sim"],
        "fc_solve": solve,
        "fc_other": fc - solve,
        "bus": wall - cpu["sim"] - fc,
        "recorder": cpu.get("recorder_process", 0.0),
        "wall": wall,
    }


def process_cpu(summary: dict) -> dict:
    """Per-tick CPU milliseconds of each node's whole process (all threads), idle-corrected."""
    return {
        k.removesuffix("_process"): v * 1e3 / summary["ticks"]
        for k, v in summary["cpu_s"].items()
        if k.endswith("_process")
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs",
        type=int,
        default=15,
        help="fresh stacks, one flight each (default 15: single runs spread 43-88x here)",
    )
    parser.add_argument("--no-recorder", action="store_true", help="sim and fc only")
    parser.add_argument(
        "--preset", help="sim and fc preset: paper or held (5 Hz rotor speeds held, no inner loop)"
    )
    parser.add_argument(
        "--sensors",
        choices=("truth", "simulated"),
        default=load_timing().sensors,
        help="what the fc flies on (timing.toml sensors; default: as shipped)",
    )
    args = parser.parse_args()
    cpu_name = cpu_model()
    load_before = os.getloadavg()
    rows = []
    for run in range(args.runs):  # a fresh stack per flight: every flight starts at rest
        with tempfile.TemporaryDirectory() as tmp:
            summary = fly_once(
                Path(tmp), recorder=not args.no_recorder, preset=args.preset, sensors=args.sensors
            )
        if "ticks" not in summary:
            rows.append((summary, {}))
            print(f"run {run + 1}: {summary['result']}; load {os.getloadavg()[0]:.1f}", flush=True)
            continue
        b = breakdown(summary)
        rows.append((summary, b))
        print(
            f"run {run + 1}: {summary['result']}, {summary['ticks']} ticks, "
            f"sim {summary['sim_s']:.1f} s, wall {summary['wall_s']:.2f} s, "
            f"RTF {summary['sim_s'] / summary['wall_s']:.1f}x; per tick ms: "
            + ", ".join(f"{k} {v:.3f}" for k, v in b.items())
            + "; process CPU ms per tick: "
            + ", ".join(f"{k} {v:.3f}" for k, v in process_cpu(summary).items())
            + f"; load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
    done = [(s, b) for s, b in rows if s["result"] == "completed"]
    rtf = [s["sim_s"] / s["wall_s"] for s, _ in done]
    keys = ("sim", "fc_solve", "fc_other", "bus", "recorder", "wall")
    med = {k: round(statistics.median(b[k] for _, b in done), 4) for k in keys} if done else {}
    procs = [process_cpu(s) for s, _ in done]
    med_cpu = (
        {k: round(statistics.median(p[k] for p in procs), 4) for k in procs[0]} if done else {}
    )
    print(
        json.dumps(
            {
                "median_rtf": round(statistics.median(rtf), 1) if rtf else None,
                "breakdown_ms": med,
                "process_cpu_ms": med_cpu,
                "rtf_runs": [round(r, 1) for r in rtf],
                "completed": f"{len(done)}/{len(rows)}",
                "recorder": not args.no_recorder,
                "preset": args.preset,
                "sensors": args.sensors,
                "machine": cpu_name,
                "cores": os.cpu_count(),
                "load_before": load_before,
                "load_after": os.getloadavg(),
                "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            }
        )
    )


if __name__ == "__main__":
    main()
