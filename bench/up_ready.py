"""How soon ``tandem-gcs up`` is ready (issue 27: <= 3 s): from the command to its "stack up"
line (every node's heartbeat heard by ``up`` itself), and to every node heard by a ground
session opened before it, as ``bench/campaign_rate.py``'s ``up_ready_s`` measures it.

    python bench/up_ready.py [--runs 3] [--port-offset 500]

The stack runs on a copy of config/ (its own key ring) with its ports moved by
``--port-offset``. One JSON line per run, then one with the minimum and the mean.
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

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common.config import default_config_dir  # noqa: E402
from ground.campaign.config import config_texts, write_config_texts  # noqa: E402
from ground.flight import Session  # noqa: E402
from messages import ports  # noqa: E402
from messages.config import ensure_local_keyring, load_bus_config  # noqa: E402

BIN = Path(sys.executable).parent
NODES = ("sim", "fc", "recorder")
TIMEOUT_S = 180.0


def one_run(work: Path, offset: int) -> dict:
    """One ``tandem-gcs up``: seconds to its "stack up" line and to every node heard by a
    session opened first."""
    cfg = write_config_texts(config_texts(default_config_dir()), work / "config")
    ensure_local_keyring(cfg, env={})
    env = {k: v for k, v in os.environ.items() if not k.startswith("TANDEM_")}
    env[ports.PORT_OFFSET_ENV] = str(offset)
    connect = ports.shifted(load_bus_config(cfg, verify_keyring=False), offset).connect
    err = work / "up.err"
    with Session(cfg, connect=connect) as session, err.open("w") as err_fh:
        t0 = time.monotonic()
        up = subprocess.Popen(
            [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--log-dir", str(work / "logs")],
            stdout=subprocess.DEVNULL,
            stderr=err_fh,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=work,  # recorder.toml's relative out_dir: the recordings stay in the bench's tmp
        )
        heard_s = stack_up_s = None
        try:
            while heard_s is None or stack_up_s is None:
                now = time.monotonic() - t0
                if up.poll() is not None or now > TIMEOUT_S:
                    raise SystemExit(f"tandem-gcs up did not come up: {err.read_text()}")
                if heard_s is None and all(session.link.alive(n) for n in NODES):
                    heard_s = now
                if stack_up_s is None and "stack up" in err.read_text():
                    stack_up_s = now
                time.sleep(0.01)
        finally:
            up.send_signal(signal.SIGTERM)
            up.wait(timeout=60)
    return {"stack_up_s": round(stack_up_s, 3), "session_heard_s": round(heard_s, 3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--port-offset", type=int, default=500)
    args = p.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix="tandem-up-") as tmp:
        for i in range(args.runs):
            work = Path(tmp) / f"run{i}"
            work.mkdir()
            runs.append(one_run(work, args.port_offset))
            print(json.dumps(runs[-1]), flush=True)
    print(json.dumps({
        "date": time.strftime("%Y-%m-%d"),
        "runs": len(runs),
        "min_s": {k: min(r[k] for r in runs) for k in runs[0]},
        "mean_s": {k: round(sum(r[k] for r in runs) / len(runs), 3) for k in runs[0]},
        "load": os.getloadavg()[0],
    }))  # fmt: skip


if __name__ == "__main__":
    main()
