"""Where ``tandem-gcs demo``'s wall time goes (issue 27: <= 5 s end to end): the demo run as a
user runs it, its stderr lines stamped as they arrive, split into the start (the command to
the upload: imports, the nodes' start, numba caches, the bus sessions and TLS, every node's
first heartbeat heard), the mission upload, the announcement and start commands, the flight
(MISSION armed to complete), and the end (the last frames, the nodes' stop, the recorder's
merge, the summary printed, the exit).

    python bench/demo_timeline.py [--runs 3] [--port-offset 200] [--demo-args=--mavlink]

The minimum and the mean over ``--runs`` are printed (the load varies); the last line is one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

BIN = Path(sys.executable).parent
MARKS = {  # stderr text -> the moment it marks
    "uploading ": "upload",
    "mission accepted": "accepted",
    "MISSION (armed)": "armed",
    "MISSION complete": "complete",
}


def one_run(offset: int, work: Path, extra: list[str]) -> dict:
    """One ``tandem-gcs demo --json [extra]``: the wall time of each mark since the command, s."""
    env = dict(os.environ, TANDEM_PORT_OFFSET=str(offset))
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "demo", "--json", "--log-dir", str(work / "logs"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        cwd=work,  # recorder.toml's relative out_dir: the recordings stay in the bench's tmp
        env=env,
    )
    marks: dict[str, float] = {}

    def read_stderr() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            for text, mark in MARKS.items():
                if text in line and mark not in marks:
                    marks[mark] = time.monotonic() - t0

    reader = threading.Thread(target=read_stderr)
    reader.start()
    assert proc.stdout is not None
    out = proc.stdout.read()  # (stderr is the reader's)
    proc.wait()
    marks["exit"] = time.monotonic() - t0
    reader.join()
    summary = json.loads(out) if proc.returncode in (0, 1) and out.strip() else {}
    if proc.returncode != 0 or set(MARKS.values()) - set(marks):
        raise SystemExit(f"demo exit {proc.returncode}: marks {marks}")
    return {
        "start_s": marks["upload"],
        "upload_s": marks["accepted"] - marks["upload"],
        "announce_and_start_s": marks["armed"] - marks["accepted"],
        "flight_s": marks["complete"] - marks["armed"],
        "end_stop_summary_s": marks["exit"] - marks["complete"],
        "total_s": marks["exit"],
        "flight_wall_s": summary.get("wall_s"),
        "result": summary.get("result"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--port-offset", type=int, default=200)
    p.add_argument("--demo-args", default="", help="more arguments to the demo, one string")
    args = p.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix="tandem-demo-") as tmp:
        for i in range(args.runs):
            work = Path(tmp) / f"run{i}"
            work.mkdir()
            runs.append(one_run(args.port_offset, work, args.demo_args.split()))
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v
                              for k, v in runs[-1].items()}), flush=True)  # fmt: skip
    keys = [k for k, v in runs[0].items() if isinstance(v, float)]
    out = {
        "date": time.strftime("%Y-%m-%d"),
        "runs": len(runs),
        "min_s": {k: round(min(r[k] for r in runs), 3) for k in keys},
        "mean_s": {k: round(sum(r[k] for r in runs) / len(runs), 3) for k in keys},
        "load": os.getloadavg()[0],
        "demo_args": args.demo_args,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
