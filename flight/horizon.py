"""The MPC reference over the horizon from a payload trajectory."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flight.model import X_PAYLOAD_POS, X_PAYLOAD_VEL

#: ``reference(t_s) -> (position (3,) m, velocity (3,) m/s)`` of the payload, world frame z up,
#: at absolute sim time ``t_s``. A source with ``takes_arrays = True`` (flight.reference.Shifted)
#: also takes times (K,) and returns (K, 3) arrays: the horizon is then one call.
ReferenceSource = Callable[[float], tuple[np.ndarray, np.ndarray]]


def reference_horizon(
    reference: ReferenceSource, t0_s: float, horizon: int, dt_s: float, trim_x: np.ndarray
) -> np.ndarray:
    """Reference states (N+1, 26) at t0_s + t * dt_s, t = 0..N.

    Each row is ``trim_x`` with the payload position and velocity replaced by the reference's.
    """
    ref = np.tile(np.asarray(trim_x, float), (horizon + 1, 1))
    if getattr(reference, "takes_arrays", False):
        position, velocity = reference(t0_s + np.arange(horizon + 1) * dt_s)
        ref[:, X_PAYLOAD_POS] = position
        ref[:, X_PAYLOAD_VEL] = velocity
        return ref
    for t in range(horizon + 1):
        position, velocity = reference(t0_s + t * dt_s)
        ref[t, X_PAYLOAD_POS] = position
        ref[t, X_PAYLOAD_VEL] = velocity
    return ref
