"""How long a node takes to exit after its SIGTERM (issue 27: every stack stop, ``demo``'s end,
waits for the slowest): tandem-sim, tandem-fc and tandem-recorder, each started alone by its
console script, left ``--settle`` s to start, then sent SIGTERM.

    python bench/node_exit.py [--runs 2] [--settle 8] [--port-offset 500]

The nodes use config/ with their ports moved by ``--port-offset``; the recorder writes into a
temporary directory. One JSON line per run (seconds from SIGTERM to exit, and the exit code),
then the minimum per node over the runs it exited 0 (a node still starting when the SIGTERM
came dies of it: -15, raise ``--settle``).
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

BIN = Path(sys.executable).parent
NODES = {"sim": ["tandem-sim"], "fc": ["tandem-fc", "run"], "recorder": ["tandem-recorder"]}


def exit_s(argv: list[str], settle_s: float, offset: int, work: Path) -> tuple[float, int]:
    """(seconds from SIGTERM to exit, exit code) of one node."""
    env = dict(os.environ, TANDEM_PORT_OFFSET=str(offset))
    proc = subprocess.Popen(
        [str(BIN / argv[0]), *argv[1:]],
        env=env,
        cwd=work,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(settle_s)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=60)
    return time.monotonic() - t0, code


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--settle", type=float, default=8.0, help="s from start to SIGTERM")
    p.add_argument("--port-offset", type=int, default=500)
    args = p.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix="tandem-exit-") as tmp:
        for _ in range(args.runs):
            run = {}
            for name, argv in NODES.items():
                seconds, code = exit_s(argv, args.settle, args.port_offset, Path(tmp))
                run[name] = {"exit_s": round(seconds, 3), "code": code}
            runs.append(run)
            print(json.dumps(run), flush=True)
    # a node killed by the SIGTERM itself (-15: its handler not installed yet) does not count
    best = {
        n: min((r[n]["exit_s"] for r in runs if r[n]["code"] == 0), default=None) for n in NODES
    }
    print(json.dumps({"date": time.strftime("%Y-%m-%d"), "min_exit_s": best,
                      "load": os.getloadavg()[0]}))  # fmt: skip


if __name__ == "__main__":
    main()
