"""The recorder's CPU against the simulator's at three lockstep speeds (issue 13, point 1).

Each case starts a fresh sim, fc and recorder on private ports and reads every node's
process CPU (all threads, /proc; not the recorder's ``rerun rrd optimize`` children, every
30 segments, which a window over ~25 s would meet) over a window inside the case:

- ``hold``: armed, no mission, the default idle pace (real time, 5 ticks per second);
- ``1x``: a spiral paced at wall-clock speed (timing.toml ``speed_factor = 1``);
- ``full``: a spiral flat out (``speed_factor = 0``, the default).

    python bench/recorder_vs_sim.py [--cases hold,1x,full] [--window 10]

Prints each node's CPU in ms per wall second and the recorder / sim ratio per case, then one
JSON line: ``{"cases": {case: {"sim_ms_per_s", "fc_ms_per_s", "recorder_ms_per_s",
"recorder_over_sim"}}, "machine", "load_before", "load_after", "date_utc"}``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import cpu_model, process_cpu_s  # noqa: E402
from tests.sil import BIN, Node, gcs, make_config_dir  # noqa: E402

SETTLE_S = 2.0  # s of wall after the case (hold, or the mission) starts before the window opens
MISSION_START_TIMEOUT_S = 120.0  # s of wall for the upload and start of a flight
FULL_SPEED_DURATION_S = 2400.0  # the flat-out spiral: ~24 s of wall at 100x, longer than the window
PROGRESS_WAIT_S = 10.0  # s of wall for fly's next progress line after the window (1x: 5 s apart)


def _follow(fly: subprocess.Popen, lines: list[str], flying: threading.Event) -> None:
    """Collect ``fly``'s stderr lines; set ``flying`` at its first progress line (t = ...)."""
    for line in fly.stderr:
        lines.append(line.rstrip())
        if line.lstrip().startswith("t = "):
            flying.set()


def run_case(case: str, window_s: float, tmp: Path) -> dict:
    """CPU ms per wall second of each node over ``window_s`` inside ``case``."""
    speed = "1" if case == "1x" else "0"
    cfg = make_config_dir(
        tmp, **{"timing.toml": [(r"(?m)^speed_factor = [0-9.]+", f"speed_factor = {speed}")]}
    )
    commands = {
        "sim": ["tandem-sim", "--config", str(cfg)],
        "fc": ["tandem-fc", "run", "--config", str(cfg)],
        "recorder": ["tandem-recorder", "--config", str(cfg), "--out", str(tmp)],
    }
    nodes: dict[str, Node] = {}
    fly = None
    try:
        for name, argv in commands.items():
            nodes[name] = Node(name, argv, tmp)
        for name in nodes:
            if gcs(cfg, "ping", "--node", name, "--timeout", "60").returncode != 0:
                raise RuntimeError(f"{name} not heard:\n{nodes[name].log()}")
        if gcs(cfg, "arm").returncode != 0:
            raise RuntimeError("arm refused")
        lines: list[str] = []
        if case != "hold":
            duration = window_s + 2 * SETTLE_S + 15 if case == "1x" else FULL_SPEED_DURATION_S
            fly = subprocess.Popen(
                [str(BIN / "tandem-gcs"), "fly", "spiral", "--no-blend", "--json"]
                + ["--duration", str(duration), "--climb", "0.005", "--config", str(cfg)],
                cwd=tmp,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            flying = threading.Event()  # fly's first progress line: the mission runs
            threading.Thread(target=_follow, args=(fly, lines, flying), daemon=True).start()
            if not flying.wait(MISSION_START_TIMEOUT_S):
                raise RuntimeError(f"{case}: no mission after {MISSION_START_TIMEOUT_S} s: {lines}")
        time.sleep(SETTLE_S)
        before = {n: process_cpu_s(node.proc.pid) for n, node in nodes.items()}
        t0 = time.monotonic()
        time.sleep(window_s)
        after = {n: process_cpu_s(node.proc.pid) for n, node in nodes.items()}
        wall = time.monotonic() - t0
        dead = [n for n, node in nodes.items() if not node.alive()]
        if dead:
            raise RuntimeError(f"{case}: {dead} exited inside the window")
        if fly is not None:  # still flying after the window: a progress line comes after it
            seen = len(lines)
            deadline = time.monotonic() + PROGRESS_WAIT_S
            while len(lines) == seen and fly.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            if len(lines) == seen or not lines[-1].lstrip().startswith("t = "):
                raise RuntimeError(f"{case}: the flight ended inside the window: {lines[-1:]}")
    finally:
        if fly is not None:
            fly.kill()
            fly.wait(timeout=30)
        for node in nodes.values():
            node.stop(timeout=30)
    ms = {n: (after[n] - before[n]) * 1e3 / wall for n in nodes}
    return {
        "sim_ms_per_s": round(ms["sim"], 1),
        "fc_ms_per_s": round(ms["fc"], 1),
        "recorder_ms_per_s": round(ms["recorder"], 1),
        "recorder_over_sim": round(ms["recorder"] / ms["sim"], 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="hold,1x,full", help="comma-separated: hold,1x,full")
    parser.add_argument("--window", type=float, default=10.0, help="CPU window per case, wall s")
    args = parser.parse_args()
    cases = args.cases.split(",")
    unknown = set(cases) - {"hold", "1x", "full"}
    if unknown:
        parser.error(f"--cases: unknown {sorted(unknown)}")
    machine = cpu_model()
    load_before = os.getloadavg()
    results = {}
    for case in cases:
        with tempfile.TemporaryDirectory() as tmp:
            results[case] = run_case(case, args.window, Path(tmp))
        r = results[case]
        print(
            f"{case}: CPU ms per s: sim {r['sim_ms_per_s']}, fc {r['fc_ms_per_s']}, "
            f"recorder {r['recorder_ms_per_s']} (recorder / sim {r['recorder_over_sim']})",
            flush=True,
        )
    print(
        json.dumps(
            {
                "cases": results,
                "machine": machine,
                "load_before": load_before,
                "load_after": os.getloadavg(),
                "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            }
        )
    )


if __name__ == "__main__":
    main()
