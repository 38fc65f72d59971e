"""SIL real-time factor with bus security off, signed, and signed + Zenoh TLS (not a test).

Per run and mode, a fresh lockstep stack on private loopback ports (tandem-sim and tandem-fc
run as processes, own key ring) flies ``tandem-gcs fly spiral --no-blend --json`` (the
paper's step-start spiral, MPC); RTF = sim_s / wall_s of the fly summary. Modes alternate
within each run (off, signed, tls, off, ...) so a change of machine load hits all of them.
The payload-trace digest of each flight (tests/test_seams_identical.py) is printed too:
security must not change a single byte of the flight.

    python bench/security_rtf.py [--runs 3] [--duration 30]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.sil import Node, Tap, gcs, make_config_dir, summary_of  # noqa: E402
from tests.test_seams_identical import digest, trace  # noqa: E402

MODES = {"off": ("false", "false"), "signed": ("true", "false"), "tls": ("true", "true")}


def fly(tmp: Path, mode: str, duration: float) -> tuple[float, str]:
    """(RTF, trace digest) of one flight in a fresh stack with security ``mode``."""
    enabled, tls = MODES[mode]
    edits = [
        (r"^enabled = (true|false)", f"enabled = {enabled}"),
        (r"^zenoh_tls = (true|false)", f"zenoh_tls = {tls}"),
    ]
    cfg = make_config_dir(tmp, **{"bus.toml": edits})
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp)
    tap = Tap(cfg, ["TANDEM_SIM_STATE", "HIL_ACTUATOR_CONTROLS", "TANDEM_CONTROLLER_STATUS"])
    try:
        for node in ("sim", "fc"):
            if gcs(cfg, "ping", "--node", node, "--timeout", "60").returncode != 0:
                raise RuntimeError(f"{node} not heard:\n{sim.log()}\n{fc.log()}")
        result = gcs(cfg, "fly", "spiral", "--no-blend", "--duration", str(duration), "--json")
        s = summary_of(result)
        if result.returncode != 0:
            raise RuntimeError(f"fly failed: {s}")
        time.sleep(0.5)
        rows = trace(tap, int(duration * 1e6))
        h = hashlib.sha256("".join(digest(r) for r in rows.values()).encode()).hexdigest()
        return s["sim_s"] / s["wall_s"], h[:16]
    finally:
        tap.close()
        sim.stop()
        fc.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--duration", type=float, default=30.0, help="spiral length, s")
    args = parser.parse_args()
    rtf: dict[str, list[float]] = {m: [] for m in MODES}
    digests: dict[str, set[str]] = {m: set() for m in MODES}
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            for mode in MODES:
                r, h = fly(Path(tmp) / f"{mode}{run}", mode, args.duration)
                rtf[mode].append(r)
                digests[mode].add(h)
                print(f"run {run} {mode:6s} RTF {r:5.2f}  trace {h}", flush=True)
    med = {m: statistics.median(v) for m, v in rtf.items()}
    for m in MODES:
        print(f"{m:6s} median RTF {med[m]:5.2f} ({', '.join(f'{x:.2f}' for x in rtf[m])})")
    print(
        json.dumps({"median_rtf": med, "trace_digests": {m: sorted(d) for m, d in digests.items()}})
    )


if __name__ == "__main__":
    main()
