"""The inner loop's cost per 100 Hz step and per 5 Hz tick, with and without the gust rejection.

Flies the blended spiral in 0.1 N gusts (seed 1, 30 s) in one process: the fc's cascade
(flight.run.build_inner_loop, the default MPC) on the simulator's plant, as tandem-fc calls
it. Every call the lockstep fc makes of the inner loop is timed:

  step   InnerLoop.command: one 100 Hz state -> rotor speeds (force observer, feedforward,
         rotor estimate and LQR correction)
  tick   InnerLoop.plan_state + InnerLoop.start_tick: the tube's plan state and the tick's
         nominal (21 ZOH steps) and step-0 command, once per 5 Hz tick

for controller.toml as shipped ("gust rejection") and with its gust settings off (rotor_lag_s,
force_time_constant_s, tube_reset_m = 0: the loop as it was before). Medians and p99 over the
flight in microseconds, and one JSON line. Each call is timed once (a flight is not
repeatable call by call); the load is printed with the result.

    python bench/inner_step.py
"""

from __future__ import annotations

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
from common.timing import load_timing  # noqa: E402
from common.vehicle import load_vehicle  # noqa: E402
from flight.config import load_controller_config  # noqa: E402
from flight.estimator import state_of  # noqa: E402
from flight.laws import build_laws  # noqa: E402
from flight.linearize import discrete_model  # noqa: E402
from flight.run import build_inner_loop, laws_config  # noqa: E402
from ground.trajectories import Blended, Spiral  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402

DURATION_S = 30.0


def fly(cfg) -> tuple[list[float], list[float]]:
    """(per-step, per-tick) wall times in seconds of one gust flight with ``cfg``."""
    vehicle, timing = load_vehicle(), load_timing()
    dm = discrete_model(vehicle, timing.control_period_s)
    sim = load_sim_config()
    sim = dataclasses.replace(
        sim,
        disturbances=dataclasses.replace(sim.disturbances, gust_force_std_n=0.1, gust_seed=1),
    )
    plant = Plant(vehicle, sim)
    law = build_laws(dm, laws_config(cfg, timing), vehicle)["mpc"]
    loop = build_inner_loop(dm, cfg, timing, vehicle)
    reference = Blended(Spiral(duration_s=DURATION_S), (0.0, 0.0, 0.0)).sample
    u_prev, steps, ticks = plant.trim_rotor_speeds.copy(), [], []
    for k in range(round(DURATION_S / timing.control_period_s)):
        x = state_of(plant.published_state())
        t0 = time.perf_counter()
        x_plan = loop.plan_state(x)
        t1 = time.perf_counter()
        u0 = law.control(x, reference, k * timing.control_period_s, u_prev, x_plan).u
        t2 = time.perf_counter()
        u = loop.start_tick(x_plan, u0, law.disturbance(), x=x)
        ticks.append(time.perf_counter() - t2 + t1 - t0)
        for j in range(loop.steps):
            if j:
                xj = state_of(plant.published_state())
                t0 = time.perf_counter()
                u = loop.command(xj, j)
                steps.append(time.perf_counter() - t0)
            plant.set_rotor_speeds(u)
            if plant.advance(loop.period_s) is not None:
                raise SystemExit(f"the gust flight diverged at {plant.state().time_s:.2f} s")
        u_prev = loop.applied_mean()
    return steps, ticks


def main() -> int:
    shipped = load_controller_config()
    before = dataclasses.replace(
        shipped,
        inner_loop=dataclasses.replace(
            shipped.inner_loop, rotor_lag_s=0.0, force_time_constant_s=0.0, tube_reset_m=0.0
        ),
    )
    fly(shipped)  # warm the caches and kernels
    out = {}
    for name, cfg in (("gust rejection", shipped), ("without", before)):
        steps, ticks = fly(cfg)
        out[name] = {
            "step_p50_us": float(np.median(steps) * 1e6),
            "step_p99_us": float(np.percentile(steps, 99) * 1e6),
            "tick_p50_us": float(np.median(ticks) * 1e6),
            "tick_p99_us": float(np.percentile(ticks, 99) * 1e6),
        }
        r = out[name]
        print(
            f"{name:15s} step p50 {r['step_p50_us']:6.1f} us  p99 {r['step_p99_us']:6.1f} us"
            f"   tick p50 {r['tick_p50_us']:6.1f} us  p99 {r['tick_p99_us']:6.1f} us"
        )
    load = os.getloadavg()
    print(f"{cpu_model()}, load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    out.update(date=datetime.date.today().isoformat(), machine=cpu_model(), load=list(load))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
