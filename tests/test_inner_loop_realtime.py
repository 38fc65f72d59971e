"""The inner loop in real time: its force observer pairs each state with the command that was
in effect (one actuator period of delay), also across a tick's start.

In real time a tick's own move is replaced at its apply time by the inner loop's command for
the activation state; counting the move in the delay chain as well shifted the chain by one
entry per tick, and the observer saw a force that is not there (the review of session 11:
0.018 / 0.045 N for moves 20 / 50 rad/s off the loop's command; gusts of 0.05-0.2 N are what
it rejects).
"""

from __future__ import annotations

import numpy as np

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.linearize import discrete_model, discretize
from flight.observer import rate_rows
from flight.run import build_inner_loop


def test_a_force_free_plant_shows_no_force_across_real_time_ticks():
    vehicle, cfg = load_vehicle(), load_controller_config()
    timing = load_timing().overridden(mode="realtime")
    dm = discrete_model(vehicle, timing.control_period_s)
    loop = build_inner_loop(dm, cfg, timing, vehicle)
    assert loop is not None and loop.observer is not None
    n, m = dm.Bc.shape
    a, b = discretize(dm.Ac, np.hstack([dm.Bc, rate_rows(n)]), timing.actuator_period_s)
    b = b[:, :m]  # the observer's own model at the inner period, force-free
    x_trim, u_trim = np.asarray(dm.trim.x, float), np.asarray(dm.trim.u, float)
    dx = np.zeros(n)
    previous = None  # sent at the last state: in effect from this state to the next (the
    # first command from its own state on, as the loop takes it before any command)
    peak_n = 0.0
    for offset in (20.0, -50.0, 50.0, -20.0, 30.0):
        u_plan = u_trim.copy()
        u_plan[0] += offset  # the tick's move, off the loop's command
        for step in range(loop.steps):
            x = x_trim + dx
            if step == 0:  # the node: the plan activates, then the first state's command
                assert loop.start_tick(x, u_plan, None, x=None) is None
            sent = loop.command(x, step)  # acts one actuator period later (its apply time)
            peak_n = max(peak_n, float(np.max(np.abs(loop.observer.force))))
            dx = a @ dx + b @ ((sent if previous is None else previous) - u_trim)
            previous = sent
    assert np.all(np.isfinite(dx))
    assert peak_n < 1e-6, f"a force estimate of {peak_n:.3g} N on a force-free plant"
