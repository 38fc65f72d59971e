"""Recorder cost: log N controller ticks (state + status + actuator command each) to a file in
the writer's batches (``--batch`` ticks per batch = one ``send_columns`` per entity), then
read the file back with the report's reader. No bus: this is the writer's own cost.

    python bench/recorder_rate.py [--ticks 1500] [--batch 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from common.bounds import load_bounds
from common.config import default_config_dir
from common.vehicle import load_vehicle
from ground.rrd_reader import read_recording
from messages.dialect import mavlink as mav
from recorder.config import load_recorder_config
from recorder.views import FlightLog


def messages(k: int):
    """The three messages of tick k (plausible values, z up)."""
    t_us = k * 200_000
    s = np.sin(0.1 * k)
    state = mav.MAVLink_tandem_sim_state_message(
        t_us,
        k,
        [0.2, 0.7 + s, 0.7, 0.2, -0.7, 0.7],
        [0.0] * 6,
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0] * 6,
        [s, 0.0, 0.0],
        [0.0] * 3,
        [1.4, 1.4],
        3,
        1,
        [449.0] * 8,
    )
    pred = [0.0] * 16
    status = mav.MAVLink_tandem_controller_status_message(
        t_us,
        k,
        0,
        2,
        0,
        0,
        0.002,
        12,
        1.0,
        0.0,
        0.19,
        0,
        0.003,
        [s, 0.0, 0.0],
        10,
        pred,
        pred,
        pred,
    )
    command = mav.MAVLink_hil_actuator_controls_message(t_us, [0.64] * 16, 2, 1)
    for m in (state, status, command):
        m.pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    return state, status, command


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--ticks", type=int, default=1500, help="controller ticks (default 1500 = 300 s)"
    )
    p.add_argument("--batch", type=int, default=10, help="ticks per writer batch (default 10)")
    args = p.parse_args()
    cfg_dir = default_config_dir()
    static = {
        "vehicle": load_vehicle(cfg_dir),
        "bounds": load_bounds(cfg_dir),
        "config_files": {f.stem: f.read_text() for f in sorted(cfg_dir.glob("*.toml"))},
    }
    batches = [messages(k) for k in range(args.ticks)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        log = FlightLog(path, None, static, load_recorder_config(cfg_dir))
        t0 = time.perf_counter()
        seq = 0
        for k, tick in enumerate(batches):
            for msg in tick:
                log.log(msg, seq, time.time())
                seq += 1
            if (k + 1) % args.batch == 0:
                log.flush()
        t_log = time.perf_counter() - t0
        log.close("closed")
        t_close = time.perf_counter() - t0 - t_log
        size = path.stat().st_size
        t1 = time.perf_counter()
        rec = read_recording(path)
        t_read = time.perf_counter() - t1
    assert rec.message_count() == seq
    print(f"ticks {args.ticks}, messages {seq}")
    print(
        f"log: {t_log * 1e6 / args.ticks:.0f} us per tick ({t_log * 1e6 / seq:.0f} us per message)"
    )
    print(f"flush + close: {t_close:.2f} s; file {size / args.ticks / 1e3:.1f} kB per tick")
    print(f"read back: {t_read:.2f} s ({t_read * 1e6 / seq:.0f} us per message)")


if __name__ == "__main__":
    main()
