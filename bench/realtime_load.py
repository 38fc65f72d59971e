"""Real time under load: ``tandem-gcs up --realtime`` flies the paper's spiral while two lockstep
stacks fly flat out beside it and CPU hogs spin, all on this machine (private ports).

    python bench/realtime_load.py [--hogs 4] [--lockstep-stacks 2] [--duration 30]

Prints the real-time flight's summary line (result, tracking, missed deadlines, latency) and
the simulator's late-command report. Everything it starts is stopped by pid at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.sil import BIN, make_config_dir  # noqa: E402

HOG = "while True: pass"


def start_stack(tmp: Path, name: str, realtime: bool) -> tuple[Path, subprocess.Popen]:
    where = tmp / name
    where.mkdir()
    cfg = make_config_dir(where)
    args = [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--no-mavlink"]
    args += ["--log-dir", str(where / "logs"), "--start-timeout", "300"]
    args += ["--realtime"] if realtime else []
    err = open(where / "up.err", "w")  # noqa: SIM115 (closed with the process)
    return cfg, subprocess.Popen(args, cwd=where, stderr=err, stdin=subprocess.DEVNULL)


def ping(cfg: Path, node: str) -> bool:
    out = subprocess.run(
        [str(BIN / "tandem-gcs"), "ping", "--node", node, "--timeout", "300", "--config", str(cfg)],
        capture_output=True,
        timeout=360,
    )
    return out.returncode == 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hogs", type=int, default=4)
    p.add_argument("--lockstep-stacks", type=int, default=2)
    p.add_argument("--duration", type=float, default=30.0, help="real-time spiral, s")
    args = p.parse_args()
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        try:
            rt_cfg, rt_up = start_stack(tmp, "realtime", True)
            procs.append(rt_up)
            side = []
            for i in range(args.lockstep_stacks):  # one at a time: start-up is the heavy part
                side.append(start_stack(tmp, f"lockstep{i}", False))
                procs.append(side[-1][1])
            for cfg in [rt_cfg, *(c for c, _ in side)]:
                if not ping(cfg, "recorder"):
                    raise SystemExit(
                        f"stack of {cfg} did not come up:\n{(cfg.parent / 'up.err').read_text()}"
                    )
            for cfg, _ in side:  # flat-out lockstep flights beside, longer than the measurement
                procs.append(
                    subprocess.Popen(
                        [str(BIN / "tandem-gcs"), "fly", "figure8", "--duration", "3000"]
                        + ["--config", str(cfg)],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
            procs += [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
            time.sleep(3.0)
            load = os.getloadavg()[0]
            fly = subprocess.run(
                [str(BIN / "tandem-gcs"), "fly", "spiral", "--no-blend", "--json"]
                + ["--duration", str(args.duration), "--config", str(rt_cfg)],
                capture_output=True,
                text=True,
                timeout=10 * args.duration + 120,
            )
            load_end = os.getloadavg()[0]
        finally:
            for proc in reversed(procs):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT if proc in procs[:3] else signal.SIGTERM)
            for proc in procs:
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
        summary = json.loads(fly.stdout.strip().splitlines()[-1]) if fly.stdout.strip() else {}
        sim_log = (tmp / "realtime" / "logs" / "sim.log").read_text(errors="replace")
        fc_log = (tmp / "realtime" / "logs" / "fc.log").read_text(errors="replace")
    late = re.findall(r"\((\d+) late so far\)", sim_log)
    print(f"load average at start / end of the flight: {load:.1f} / {load_end:.1f}")
    print(f"fly exit {fly.returncode}: " + json.dumps(summary))
    print(f"sim late commands reported: {late[-1] if late else 0}")
    for line in (sim_log + fc_log).splitlines():
        if "real-time priority" in line:
            print(line.strip())
    if fly.returncode not in (0, 1):
        print(fly.stderr[-2000:])


if __name__ == "__main__":
    main()
