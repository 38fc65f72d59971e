"""The MPC reference over the horizon from a payload trajectory."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# Payload position and velocity entries of the paper's 26-state.
PAYLOAD_POSITION = np.array([0, 2, 4])
PAYLOAD_VELOCITY = np.array([1, 3, 5])

Sample = Callable[[float], tuple[np.ndarray, np.ndarray]]


def reference_horizon(
    sample: Sample, t0_s: float, horizon: int, dt_s: float, trim_x: np.ndarray
) -> np.ndarray:
    """Reference states (N+1, 26) at t0_s + t * dt_s, t = 0..N.

    ``sample(t_s) -> (position (3,) m, velocity (3,) m/s)`` of the payload in the world
    frame; each row is ``trim_x`` with the payload position and velocity replaced.
    """
    ref = np.tile(np.asarray(trim_x, float), (horizon + 1, 1))
    for t in range(horizon + 1):
        position, velocity = sample(t0_s + t * dt_s)
        ref[t, PAYLOAD_POSITION] = position
        ref[t, PAYLOAD_VELOCITY] = velocity
    return ref
