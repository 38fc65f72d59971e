"""The fc's EKF per actuator step, in one process (issue 22's cost): flight/ekf.py's CableEkf on
the simulator's plant near hover, fed as a lockstep step feeds it.

Per 10 ms step: 4 IMU samples per quad (400 Hz; gyro and accelerometer, noise-free) and one
motion-capture frame of the three bodies delivered 3 IMU steps (7.5 ms) after its capture (a
rewind of 3 steps, as the shipped 7 ms latency gives); then ``advance_to`` the step's end.
The wall time of each step's calls (add_imu, add_mocap, advance_to), median and p90 over
``--steps`` steps after a warm-up, with the shipped ``[estimator]``: without the payload
marker (the accelerometer fused) and with it (not fused: gyro and mocap only).

    python bench/ekf_step.py [--steps 1000]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.machine import cpu_model  # noqa: E402
from common.vehicle import load_vehicle  # noqa: E402
from flight.config import load_controller_config  # noqa: E402
from flight.ekf import CableEkf  # noqa: E402
from flight.linearize import discrete_model  # noqa: E402
from flight.model import PaperModel  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402
from sim.sensors import rotate_to_body  # noqa: E402

IMU_US, STEP_US, LATE_STEPS, WARMUP = 2500, 10_000, 3, 50


def run(settings, steps: int, marker: bool) -> list[float]:
    """Per-step wall times (s) of one filter over ``steps`` + WARMUP steps, the payload
    marker in the frames or not."""
    vehicle = load_vehicle()
    cfg = load_sim_config()  # physics at 2 kHz: the plant stops on the 400 Hz IMU grid
    plant = Plant(
        vehicle,
        dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, physics_rate_hz=2000)),
    )
    wobble = np.array([1.0, -1.0, 1.0, -1.0, 0.5, 0.5, -0.5, -0.5]) * 1e-4
    u = plant.trim_rotor_speeds * (1.0 + wobble)
    ekf = CableEkf(
        settings, PaperModel(vehicle), discrete_model(vehicle, 0.2), IMU_US, vehicle.cable_length
    )
    ekf.compile_kernels()
    g = np.array([0.0, 0.0, vehicle.gravity])

    def frame():
        s = plant.state()
        pos = np.vstack([s.quad_pos, s.payload_pos[None]])
        return round(s.time_s * 1e6), pos, s.quad_q.copy(), [True, True, marker]

    ekf.add_command(0, u)
    ekf.add_mocap(*frame())
    queue, times = [], []
    for _ in range(steps + WARMUP):
        samples = []
        for _ in range(STEP_US // IMU_US):
            plant.set_rotor_speeds(u)
            plant.advance(IMU_US * 1e-6)
            s = plant.state()
            t_us = round(s.time_s * 1e6)
            force = [rotate_to_body(s.quad_q[k], s.quad_acc[k] + g) for k in range(2)]
            samples.append((t_us, s.quad_rates.copy(), force))
            if t_us % STEP_US == 0:
                queue.append((t_us, frame()))
        t0 = time.perf_counter()
        for t_us, rates, force in samples:
            for k in range(2):
                ekf.add_imu(t_us, k, rates[k], force[k])
        while queue and queue[0][0] <= t_us - LATE_STEPS * IMU_US:
            ekf.add_mocap(*queue.pop(0)[1])
        ekf.advance_to(t_us)
        times.append(time.perf_counter() - t0)
    return times[WARMUP:]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000)
    args = p.parse_args()
    shipped = load_controller_config().estimator
    out = {}
    for name, marker in (("no_marker_accelerometer", False), ("marker_gyro_only", True)):
        t = np.array(run(shipped, args.steps, marker)) * 1e3
        p50, p90 = float(np.median(t)), float(np.percentile(t, 90))
        out[name] = {"p50_ms": round(p50, 3), "p90_ms": round(p90, 3)}
        print(f"{name:26s} per 10 ms step: p50 {p50:.3f} ms, p90 {p90:.3f} ms", flush=True)
    out.update(
        steps=args.steps,
        machine=cpu_model(),
        load=os.getloadavg(),
        date_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
