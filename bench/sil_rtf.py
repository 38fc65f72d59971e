"""Wall time and real-time factor of the lockstep 30 s spiral with every process running.

Starts `tandem-gcs up` (sim, fc, recorder as separate processes on private loopback ports),
flies the paper's spiral from the step start `--runs` times, and prints per flight the wall
time of the mission (first to last tick, as `fly --json` reports it) and sim_s / wall_s.

    python bench/sil_rtf.py [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.sil import BIN, gcs, make_config_dir  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    rows = []
    for run in range(args.runs):  # a fresh stack per flight: every flight starts at rest
        with tempfile.TemporaryDirectory() as tmp:
            cfg = make_config_dir(Path(tmp))
            up = subprocess.Popen(
                [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--log-dir", tmp],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0
                fly = gcs(cfg, "fly", "spiral", "--no-blend", "--json")
                summary = json.loads(fly.stdout)
            finally:
                up.send_signal(signal.SIGTERM)
                up.communicate(timeout=30)
        rows.append(summary)
        print(
            f"run {run + 1}: {summary['result']}, {summary['ticks']} ticks, "
            f"sim {summary['sim_s']:.1f} s, wall {summary['wall_s']:.2f} s, "
            f"RTF {summary['sim_s'] / summary['wall_s']:.1f}x, "
            f"solve p50 {summary['solve_ms']['p50']:.2f} ms",
            flush=True,
        )
    rtf = [r["sim_s"] / r["wall_s"] for r in rows if r["result"] == "completed"]
    print(
        f"median RTF {statistics.median(rtf):.1f}x over {len(rtf)} completed flights; "
        f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
