"""Where a stack's start-up goes (issue 27): per node, the interpreter, the imports, the
kernels and model set-up, the bus session (Zenoh, TLS and the key ring), and the wall time from
its process start to its first heartbeat heard; then the whole stack as campaigns start it.

    python bench/startup_parts.py [--runs 3]

Each part is timed in a fresh interpreter (``python -c``), so imports and numba's cache loads
are what a node's start pays; the minimum over ``--runs`` is printed (the load varies). The last
line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from common.config import default_config_dir  # noqa: E402
from ground import launcher  # noqa: E402
from ground.campaign.config import config_texts, write_config_texts  # noqa: E402
from ground.campaign.flight import alive, open_session  # noqa: E402
from messages.config import ensure_local_keyring  # noqa: E402

PY = sys.executable
# name -> code timed in a fresh interpreter (after ``import time``; CONFIG is the config dir)
PARTS = {
    "interpreter": "pass",
    "sim imports": "import sim.node, sim.plant, messages.bus",
    "fc imports": "import flight.run",
    "recorder imports": "import recorder.node",
    "sim kernels (numba cache)": (
        "from common.vehicle import load_vehicle; from sim.config import load_sim_config;"
        "from sim.plant import Plant; v = load_vehicle(CONFIG); c = load_sim_config(CONFIG);"
        "t0 = time.perf_counter(); p = Plant(v, c); p.compile_kernels()"
    ),
    "fc node build (laws, QP, kernels)": (
        "from flight.run import build_flight_node; from messages.memory_bus import MemoryNetwork;"
        "b = MemoryNetwork().bus(1, 1); t0 = time.perf_counter(); build_flight_node(CONFIG, b)"
    ),
    "bus session (Zenoh, TLS, key ring)": (
        "from messages.bus import Bus; from messages.codec import Codec;"
        "from messages.config import load_bus_config; from messages.keys import SIMULATOR;"
        "cfg = load_bus_config(CONFIG, node='simulator'); t0 = time.perf_counter();"
        "bus = Bus(cfg, Codec(*SIMULATOR)); t1 = time.perf_counter(); bus.close();"
        "print(t1 - t0); raise SystemExit"
    ),
}
NODES = ("sim", "fc", "recorder")


def part_s(code: str, config: Path) -> float:
    """Seconds of ``code`` in a fresh interpreter: from ``t0`` if the code sets it, else from
    the interpreter's start (the ``pass`` part: interpreter start-up and exit)."""
    script = (
        "import time; t0 = time.perf_counter(); "
        f"CONFIG = {str(config)!r}; {code}; print(time.perf_counter() - t0)"
    )
    t = time.perf_counter()
    out = subprocess.run([PY, "-c", script], capture_output=True, text=True, check=True)
    whole = time.perf_counter() - t
    return whole if code == "pass" else float(out.stdout.split()[-1])


def heard_s(config: Path, logs: Path) -> dict[str, float]:
    """The three nodes started as a campaign starts them: wall seconds from the start to
    each node's first heartbeat heard by a ground session (opened first)."""
    heard: dict[str, float] = {}
    with open_session(config) as session, launcher.Stack(logs) as stack:
        t0 = time.monotonic()
        common = ["--config", str(config)]
        stack.start("sim", "tandem-sim", common, loop=True)
        stack.start("fc", "tandem-fc", ["run", *common], loop=True)
        stack.start("recorder", "tandem-recorder", [*common, "--out", str(logs / "rec")])
        while len(heard) < len(NODES) and time.monotonic() - t0 < 120:
            for node in NODES:
                if node not in heard and alive(session, node):
                    heard[node] = time.monotonic() - t0
            time.sleep(0.01)
    return heard


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="tandem-startup-") as tmp:
        config = write_config_texts(config_texts(default_config_dir()), Path(tmp) / "config")
        ensure_local_keyring(config, env={})
        out: dict = {"date": time.strftime("%Y-%m-%d")}
        for name, code in PARTS.items():
            out[name] = round(min(part_s(code, config) for _ in range(args.runs)), 3)
            print(f"{name:40s} {out[name]:.3f} s", flush=True)
        runs = [heard_s(config, Path(tmp) / f"logs{i}") for i in range(args.runs)]
        for node in NODES:
            out[f"{node} heard"] = round(min(r.get(node, float("inf")) for r in runs), 3)
            print(f"{node + ' heard':40s} {out[node + ' heard']:.3f} s", flush=True)
        out["stack heard"] = round(min(max(r.values()) for r in runs), 3)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
