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


class SampledReference:
    """A reference source that keeps the positions it gave: each instant is sampled once
    (the status's reference at the tick's instant is the horizon's first point, not a second
    call). Asked times are absolute sim s; :meth:`position` answers a kept instant or
    samples a new one."""

    def __init__(self, source: ReferenceSource):
        self.source = source
        self.takes_arrays = getattr(source, "takes_arrays", False)
        self._positions: dict[float, np.ndarray] = {}

    def __call__(self, t_s):
        position, velocity = self.source(t_s)
        rows = np.reshape(position, (-1, 3))
        for t, row in zip(np.atleast_1d(np.asarray(t_s, float)).tolist(), rows, strict=True):
            self._positions.setdefault(t, row)
        return position, velocity

    def position(self, t_s: float) -> np.ndarray:
        """The payload reference position (3,) m at ``t_s``."""
        kept = self._positions.get(float(t_s))
        return kept if kept is not None else np.asarray(self(t_s)[0])
