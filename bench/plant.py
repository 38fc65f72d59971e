"""Benchmark the simulator plant: µs per RK4 physics step and the plant-only real-time factor.

Flies 30 s at the configured physics rate (default 1 kHz) in lockstep-sized chunks
(advance(0.2) = 200 steps per call, as the sim node does, with set_rotor_speeds and
state() every tick), then the same 30 s in one advance call, and a slack/re-taut run.
Open loop the plant only stays up at trim, so the commands are the trim speeds (the
cost per step does not depend on the values); every run is checked not to diverge.
Usage: python bench/plant.py [--repeats N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from common.vehicle import load_vehicle
from sim.config import load_sim_config
from sim.plant import Plant

DURATION_S = 30.0
TICK_S = 0.2


def fly_ticks(plant: Plant, commands: np.ndarray) -> tuple[float, np.ndarray]:
    """Wall time of 30 s in advance(0.2) calls with a command each tick (s), and the
    wall time of each advance call alone (s)."""
    plant.reset()
    calls = np.zeros(len(commands))
    start = time.perf_counter()
    for i, u in enumerate(commands):
        plant.set_rotor_speeds(u)
        t0 = time.perf_counter()
        plant.advance(TICK_S)
        calls[i] = time.perf_counter() - t0
        plant.state()
    elapsed = time.perf_counter() - start
    assert plant.diverged is None, plant.diverged
    return elapsed, calls


def fly_one_call(plant: Plant) -> float:
    plant.reset()
    start = time.perf_counter()
    plant.advance(DURATION_S)
    elapsed = time.perf_counter() - start
    assert plant.diverged is None, plant.diverged
    return elapsed


def fly_slack(plant: Plant) -> tuple[float, int]:
    """Free fall with inward quad velocities: cables go slack and re-taut (events)."""
    plant.reset()
    s = plant.state()
    rho = s.quad_pos - s.payload_pos
    plant.set_state(
        dataclasses.replace(
            s,
            quad_vel=np.array([[0.0, 0.4, 0.0], [0.0, -0.3, 0.0]]) - 0.1 * rho,
            rotor_speed=np.zeros(8),
        )
    )
    steps = round(3.0 / plant.step_s)
    start = time.perf_counter()
    plant.advance(3.0)
    elapsed = time.perf_counter() - start
    assert plant.diverged is None and plant.state().cable_taut.all()
    return elapsed, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="best of N runs")
    args = parser.parse_args()
    cfg = load_sim_config()
    wide = dataclasses.replace(
        cfg.divergence, geofence_min_m=(-1e4,) * 3, geofence_max_m=(1e4,) * 3
    )
    plant = Plant(load_vehicle(), dataclasses.replace(cfg, divergence=wide))
    steps = round(DURATION_S / plant.step_s)
    commands = np.tile(plant.trim_rotor_speeds, (round(DURATION_S / TICK_S), 1))
    start = time.perf_counter()
    fly_ticks(plant, commands[:1])  # compile or load the numba cache
    warmup = time.perf_counter() - start
    runs = [fly_ticks(plant, commands) for _ in range(args.repeats)]
    tick_s = min(total for total, _ in runs)
    per_call = np.concatenate([calls for _, calls in runs]) / round(TICK_S / plant.step_s)
    one_s = min(fly_one_call(plant) for _ in range(args.repeats))
    slack_s, slack_steps = min(fly_slack(plant) for _ in range(args.repeats))
    print(f"physics rate {1 / plant.step_s:.0f} Hz, {steps} steps per {DURATION_S:.0f} s flight")
    print(f"first call (numba compile or cache load): {warmup:.2f} s")
    print(
        f"RK4 step inside advance({TICK_S}): median {np.median(per_call) * 1e6:.2f} us, "
        f"best {per_call.min() * 1e6:.2f} us ({per_call.size} calls)"
    )
    print(
        f"advance({TICK_S}) ticks + state(): {tick_s * 1e6 / steps:.2f} us/step, "
        f"{DURATION_S / tick_s:.0f}x real time ({tick_s * 1e3:.1f} ms per 30 s)"
    )
    print(
        f"one advance({DURATION_S:.0f}):         {one_s * 1e6 / steps:.2f} us/step, "
        f"{DURATION_S / one_s:.0f}x real time"
    )
    print(f"slack/re-taut free fall:     {slack_s * 1e6 / slack_steps:.2f} us/step")


if __name__ == "__main__":
    main()
