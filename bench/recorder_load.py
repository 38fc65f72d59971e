"""Recorder memory and CPU beside the real stack: ``tandem-gcs up`` on private ports, one long
flight, each node's resident memory and CPU time sampled from /proc while it flies.

    python bench/recorder_load.py --realtime --duration 600   # memory over a real-time flight
    python bench/recorder_load.py --duration 120              # CPU per node in lockstep

Prints one row per sample (wall s, RSS MB and CPU s per node) and a summary: RSS at the first
and last sample and the fitted slope (MB per minute) over the second half, CPU s per node.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import process_cpu_s  # noqa: E402
from tests.sil import BIN, make_config_dir  # noqa: E402


def rss_mb(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--realtime", action="store_true", help="up --realtime (default lockstep)")
    p.add_argument("--duration", type=float, default=120.0, help="flight length, s")
    p.add_argument("--every", type=float, default=5.0, help="sample period, wall s")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cfg = make_config_dir(tmp)
        up_cmd = [str(BIN / "tandem-gcs"), "up", "--config", str(cfg)]
        up_cmd += ["--realtime"] if args.realtime else []
        err = open(tmp / "up.err", "w")  # noqa: SIM115
        up = subprocess.Popen(up_cmd, cwd=tmp, stderr=err, stdin=subprocess.DEVNULL)
        try:
            pids = {}
            deadline = time.monotonic() + 120
            while not pids and time.monotonic() < deadline:
                time.sleep(0.5)
                m = re.search(r"stack up: (.*)", (tmp / "up.err").read_text())
                if m:
                    pids = {n: int(p) for n, p in re.findall(r"(\w+) \(pid (\d+)\)", m.group(1))}
            assert pids, (tmp / "up.err").read_text()
            fly = subprocess.Popen(
                [str(BIN / "tandem-gcs"), "fly", "figure8", "--duration", str(args.duration)]
                + ["--json", "--wall-timeout", str(10 * args.duration + 120), "--config", str(cfg)],
                cwd=tmp,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
            t0 = time.monotonic()
            cpu0 = {n: process_cpu_s(pid) for n, pid in pids.items()}
            samples = []
            print("wall_s " + " ".join(f"{n}_rss_mb {n}_cpu_s" for n in pids))
            while fly.poll() is None:
                row = [time.monotonic() - t0]
                for n, pid in pids.items():
                    row += [rss_mb(pid), process_cpu_s(pid) - cpu0[n]]
                samples.append(row)
                print(" ".join(f"{v:.1f}" for v in row), flush=True)
                time.sleep(args.every)
            summary = json.loads(fly.stdout.read().strip().splitlines()[-1])
        finally:
            up.terminate()
            up.wait(timeout=60)
            err.close()
        print(
            f"flight: {summary['result']}, {summary['ticks']} ticks, wall {summary['wall_s']:.0f} s"
        )
        print(f"recording: {summary['recording']}")
        half = [s for s in samples if s[0] >= samples[-1][0] / 2]
        for i, n in enumerate(pids):
            first, last = samples[0][1 + 2 * i], samples[-1][1 + 2 * i]
            xs = [s[0] / 60 for s in half]
            ys = [s[1 + 2 * i] for s in half]
            mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
            slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / max(
                1e-9, sum((x - mx) ** 2 for x in xs)
            )
            print(
                f"{n}: RSS {first:.0f} -> {last:.0f} MB (second half {slope:+.2f} MB/min), "
                f"CPU {samples[-1][2 + 2 * i]:.1f} s over {samples[-1][0]:.0f} s wall"
            )


if __name__ == "__main__":
    main()
