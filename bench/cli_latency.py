"""Wall times of the CLI a user waits on: commands without a stack, `status` on a running
stack, and stopping `up --viewer`.

1. No stack: `tandem-gcs status` and `tandem-gcs fly spiral` (each exits 3 at once, saying
   `no stack here`), ``--runs`` times each.
2. `tandem-gcs up --no-mavlink --viewer` (the project's config, a fresh working folder):
   `tandem-gcs status` ``--runs`` times once "stack up", then SIGINT and the time until `up`
   exits, with its "stack down" line (each node's exit code: a SIGKILLed one is -9).

    TANDEM_PORT_OFFSET=400 python bench/cli_latency.py [--runs 10]

Each figure is a whole command's wall time (Python start, imports, the command) on this
machine's load; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GCS = str(Path(sys.executable).parent / "tandem-gcs")


def timed(args: list[str], cwd: str) -> tuple[float, subprocess.CompletedProcess]:
    t = time.perf_counter()
    out = subprocess.run([GCS, *args], cwd=cwd, capture_output=True, text=True, timeout=120)
    return time.perf_counter() - t, out


def stats(times: list[float]) -> dict:
    return {"median_s": round(statistics.median(times), 3), "max_s": round(max(times), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args()
    result: dict = {}
    with tempfile.TemporaryDirectory(prefix="tandem-cli-latency-") as work:
        for name, cmd in (("status", ["status"]), ("fly", ["fly", "spiral"])):
            runs = [timed(cmd, work) for _ in range(args.runs)]
            if any(r.returncode != 3 or "no stack here" not in r.stderr for _, r in runs):
                print(f"{name} without a stack: {runs[-1][1].stderr}", file=sys.stderr)
                return 1
            result[f"{name}_no_stack"] = stats([t for t, _ in runs])
        err = Path(work) / "up.err"
        up = subprocess.Popen(
            [GCS, "up", "--no-mavlink", "--viewer"],
            cwd=work,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err.open("w"),
        )
        deadline = time.monotonic() + 240
        while "stack up" not in err.read_text():
            if up.poll() is not None or time.monotonic() > deadline:
                print(f"up did not come up:\n{err.read_text()}", file=sys.stderr)
                up.kill()
                return 1
            time.sleep(0.2)
        runs = [timed(["status"], work) for _ in range(args.runs)]
        if any(r.returncode != 0 for _, r in runs):
            print(f"status failed: {runs[-1][1].stderr}", file=sys.stderr)
        result["status_running"] = stats([t for t, _ in runs])
        t = time.perf_counter()
        up.send_signal(signal.SIGINT)
        up.wait(timeout=120)
        result["up_viewer_stop_s"] = round(time.perf_counter() - t, 2)
        down = re.search(r"^stack down: .*$", err.read_text(), re.M)
        result["stack_down"] = down.group(0) if down else err.read_text()[-300:]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
