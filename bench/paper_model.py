"""Benchmark the paper model (flight/model.py): derivative call, RK4 step, 30 s plant run, design.

Run: ``python bench/paper_model.py``. Prints medians over repeats (wall clock,
after a warm-up call so numba compilation or cache loading is excluded).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from common.vehicle import load_vehicle
from flight.linearize import discrete_model
from flight.model import PaperModel


def median_time_s(fn, repeats: int, inner: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return statistics.median(samples)


def main() -> None:
    t0 = time.perf_counter()
    vehicle = load_vehicle()
    model = PaperModel(vehicle)
    dm = discrete_model(vehicle, 0.2)
    print(f"first discrete_model incl. numba load/compile: {time.perf_counter() - t0:.2f} s")
    x = dm.trim.x.copy()
    x[1::2] += 0.1  # some motion
    u = dm.trim.u + 5.0
    deriv = median_time_s(lambda: model.state_derivative(x, u), 7, 2000)
    step = median_time_s(lambda: model.rk4_step(x, u, 1e-3), 7, 2000)
    sim = median_time_s(lambda: model.simulate(x, u, 0.2, h=1e-3), 7, 20)
    lin = median_time_s(lambda: discrete_model(vehicle, 0.2), 5, 1)
    print(f"state_derivative (Python call):      {deriv * 1e6:8.2f} us")
    print(f"rk4_step (Python call):              {step * 1e6:8.2f} us")
    print(f"simulate 0.2 s at 1 ms (per step):   {sim / 200 * 1e6:8.2f} us")
    print(f"30 s plant at 1 kHz (150 x 0.2 s):   {sim * 150:8.3f} s")
    print(f"discrete_model (trim+linearize+ZOH): {lin * 1e3:8.1f} ms")
    assert np.all(np.isfinite(model.simulate(x, u, 0.2)))


if __name__ == "__main__":
    main()
