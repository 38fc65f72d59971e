"""The MPC reference over the horizon from a payload trajectory."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flight.model import X_PAYLOAD_POS, X_PAYLOAD_VEL

#: ``reference(t_s) -> (position (3,) m, velocity (3,) m/s)`` of the payload, world frame z up,
#: at absolute sim time ``t_s``
ReferenceSource = Callable[[float], tuple[np.ndarray, np.ndarray]]

# TODO(robust): flight/offline.py still imports these names; use flight.model's instead.
PAYLOAD_POSITION = X_PAYLOAD_POS
Sample = ReferenceSource


def reference_horizon(
    reference: ReferenceSource, t0_s: float, horizon: int, dt_s: float, trim_x: np.ndarray
) -> np.ndarray:
    """Reference states (N+1, 26) at t0_s + t * dt_s, t = 0..N.

    Each row is ``trim_x`` with the payload position and velocity replaced by the reference's.
    """
    ref = np.tile(np.asarray(trim_x, float), (horizon + 1, 1))
    for t in range(horizon + 1):
        position, velocity = reference(t0_s + t * dt_s)
        ref[t, X_PAYLOAD_POS] = position
        ref[t, X_PAYLOAD_VEL] = velocity
    return ref
