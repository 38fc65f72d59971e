"""How long MAVProxy takes to have the vehicle's parameters (issue 25 item 7; not a test).

One lockstep stack (tandem-sim, tandem-fc, tandem-mavlink on private loopback ports, as
tests/test_bridge_clients.py starts it), then ``--runs`` MAVProxy sessions one after the other
on the open API link, each a fresh process: the wall time from the process start to "Detected
vehicle 1:1" and from there to "Received N parameters (ftp)" (the MAVLink FTP parameter file;
a line without "(ftp)" is the PARAM_REQUEST_LIST fallback and is reported as such). Prints one
line per run and the medians.

    python bench/mavproxy_params.py [--runs 5]
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.sil import BIN  # noqa: E402
from tests.test_bridge_clients import Stack  # noqa: E402

PARAMS = re.compile(r"Received (\d+) parameters( \(ftp\))?")


def session(port: int, state_dir: Path, timeout_s: float = 30.0) -> tuple[float, float, str]:
    """(s to detection, s from detection to the parameters, how) of one MAVProxy process."""
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [str(BIN / "mavproxy.py"), f"--master=udpin:127.0.0.1:{port}",
         f"--state-basedir={state_dir}", "--logfile", str(state_dir / "mav.tlog")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    marks: dict[str, float] = {}
    how = ""

    def read() -> None:
        nonlocal how
        for line in iter(proc.stdout.readline, ""):
            now = time.monotonic()
            if "Detected vehicle 1:1" in line:
                marks.setdefault("detected", now)
            elif (m := PARAMS.search(line)) and "params" not in marks:
                marks["params"] = now
                how = f"{m.group(1)} {'ftp' if m.group(2) else 'PARAM_REQUEST_LIST'}"

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = t0 + timeout_s
    while "params" not in marks and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.stdin.close()
    proc.terminate()
    try:
        proc.wait(timeout=3)
    except subprocess.TimeoutExpired:  # MAVProxy sometimes ignores SIGTERM at exit
        proc.kill()
        proc.wait()
    if "params" not in marks or "detected" not in marks:
        raise RuntimeError(f"MAVProxy had no parameters within {timeout_s} s: {marks}")
    return marks["detected"] - t0, marks["params"] - marks["detected"], how


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        stack = Stack(tmp)
        try:
            stack.wait_ready()
            rows = []
            for i in range(args.runs):
                run_dir = tmp / f"mavproxy{i}"
                run_dir.mkdir()
                detect_s, params_s, how = session(stack.api_remote, run_dir)
                rows.append((detect_s, params_s))
                print(
                    f"run {i}: detected {detect_s:.2f} s, parameters {params_s:.2f} s later ({how})"
                )
            print(
                f"median: detected {statistics.median(r[0] for r in rows):.2f} s, parameters "
                f"{statistics.median(r[1] for r in rows):.2f} s after detection, "
                f"max {max(r[1] for r in rows):.2f} s; from the start: median "
                f"{statistics.median(sum(r) for r in rows):.2f} s, max {max(sum(r) for r in rows):.2f}"
                f" s ({args.runs} runs)"
            )
        finally:
            stack.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
