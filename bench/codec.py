"""What one frame costs in this process: encode, sign, verify and decode (not a test).

``python bench/codec.py [--n 3000]``: for the lockstep exchange's two frames
(TANDEM_SIM_STATE out of the simulator, HIL_ACTUATOR_CONTROLS out of the fc) and the sensor
path's HIGHRES_IMU, the median microseconds of each step, timed with ``time.perf_counter_ns``
over ``--n`` runs, in two child processes: one with fastcrc (pymavlink's C CRC, a dependency)
and one with it hidden, where pymavlink falls back to its pure-Python CRC loop. One JSON line
at the end: {"fastcrc": {...}, "pure_python": {...}, machine, load, date}.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import cpu_model  # noqa: E402


def child(n: int) -> dict:
    """Median us per step for each frame kind, in this process."""
    import numpy as np

    from messages.codec import Codec
    from messages.dialect import mavlink
    from messages.signing import sign_frame, signature_matches
    from messages.state import SimStateArrays, encode_sim_state

    key = bytes(range(32))
    state = SimStateArrays(
        1, 2, np.ones((2, 3)), np.ones((2, 3)), np.ones((2, 4)), np.ones((2, 3)), np.ones(3),
        np.ones(3), np.ones(2), np.ones(2, dtype=bool), np.ones(8), 0,
    )  # fmt: skip
    kinds = {
        "TANDEM_SIM_STATE": lambda: encode_sim_state(state),
        "HIL_ACTUATOR_CONTROLS": lambda: mavlink.MAVLink_hil_actuator_controls_message(
            1, [0.5] * 16, 0, 0
        ),
        "HIGHRES_IMU": lambda: mavlink.MAVLink_highres_imu_message(1, *([0.1] * 13), 0b111111, 1),
    }
    codec = Codec(1, 1)
    out = {}
    for name, build in kinds.items():
        frame = codec.encode(build())
        signed = sign_frame(frame, key, 0, 1)
        steps = {
            "encode": lambda build=build: codec.encode(build()),
            "sign": lambda frame=frame: sign_frame(frame, key, 0, 1),
            "verify": lambda signed=signed: signature_matches(signed, key),
            "decode": lambda signed=signed: codec.decode(signed),
        }
        row = {"bytes": len(signed)}
        for step, fn in steps.items():
            times = []
            for _ in range(n):
                t0 = time.perf_counter_ns()
                fn()
                times.append(time.perf_counter_ns() - t0)
            row[f"{step}_us"] = round(statistics.median(times) / 1e3, 1)
        out[name] = row
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="runs per step (default 3000)")
    parser.add_argument("--child", choices=("fastcrc", "pure_python"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        if args.child == "pure_python":
            sys.modules["fastcrc"] = None  # type: ignore[assignment]  # import fails: the fallback
        print(json.dumps(child(args.n)))
        return
    load = os.getloadavg()
    result = {}
    for mode in ("fastcrc", "pure_python"):
        proc = subprocess.run(
            [sys.executable, __file__, "--n", str(args.n), "--child", mode],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        result[mode] = json.loads(proc.stdout.strip().splitlines()[-1])
        for name, row in result[mode].items():
            print(f"{mode:12s} {name:22s} " + ", ".join(f"{k} {v}" for k, v in row.items()))
    result.update(
        machine=cpu_model(),
        cores=os.cpu_count(),
        load=[round(x, 1) for x in load],
        date_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
