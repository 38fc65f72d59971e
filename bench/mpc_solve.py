"""Per-tick MPC solve time over the 30 s closed loop (issue 2, item 7).

Default controller config (envelope on) flies the paper start (payload at rest at the
origin, spiral r = 1 m, T = 20 s, climb 0.1 m/s, reference from (1, 0, 0)) against the
paper model (RK4 1 kHz). Prints the median, p99 and max wall time of piqp update + solve
per tick, the CPU time of the solving thread per tick (``time.thread_time``: insensitive
to other processes preempting us on a shared machine), and the iteration counts. Usage: ``python bench/mpc_solve.py [--preset NAME]``.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.mpc import MpcController
from flight.offline import fly
from ground.trajectories import Spiral


class ThreadTimedMpc(MpcController):
    """The MPC, recording the solving thread's CPU time of every tick (s)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.cpu_s: list[float] = []

    def solve(self, x, x_ref, u_prev):
        t0 = time.thread_time()
        result = super().solve(x, x_ref, u_prev)
        self.cpu_s.append(time.thread_time() - t0)
        return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default=None, help="controller.toml preset")
    parser.add_argument("--duration", type=float, default=30.0, help="flight length, s")
    args = parser.parse_args()

    vehicle = load_vehicle()
    cfg = load_controller_config(preset=args.preset)
    dt_s = load_timing().control_period_s
    dm = discrete_model(vehicle, dt_s)
    mpc = ThreadTimedMpc(dm, cfg, vehicle.rotor_speed_min, vehicle.rotor_speed_max)
    x0 = dm.trim.x.copy()
    x0[:6] = 0.0
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1, duration_s=args.duration)
    wall = time.perf_counter()
    log = fly(PaperModel(vehicle), mpc, x0, traj.sample, args.duration, dt_s, dm.trim.x, dm.trim.u)
    wall = time.perf_counter() - wall

    ms = np.array([r.solve_time_s for r in log.results]) * 1e3
    it = np.array([r.iterations for r in log.results])
    fallbacks = sum(r.fallback for r in log.results)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}"
    )
    print(
        f"preset: {args.preset or 'default'}  solver: {cfg.solver}  QP: {mpc.qp_size}"
    )
    print(f"ticks: {len(ms)}  fallbacks: {fallbacks}  diverged_at_s: {log.diverged_at_s}")
    print(
        f"solve wall ms: median {np.median(ms):.3f}  p99 {np.percentile(ms, 99):.3f}  "
        f"max {ms.max():.3f}"
    )
    cpu = np.array(mpc.cpu_s) * 1e3
    print(
        f"thread CPU ms per tick: median {np.median(cpu):.3f}  p99 {np.percentile(cpu, 99):.3f}  "
        f"max {cpu.max():.3f}"
    )
    print(
        f"iterations: median {np.median(it):.0f}  p99 {np.percentile(it, 99):.0f}  max {it.max()}"
    )
    print(f"closed loop wall time: {wall:.2f} s for {args.duration:g} s flown")


if __name__ == "__main__":
    main()
