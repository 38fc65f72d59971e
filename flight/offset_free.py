"""Offset-free MPC: the MPC with an estimated disturbance in its model and a matching target.

Each tick: the observer (flight.observer) folds in the new state and the input applied
over the last period; the target (flight.target) turns the disturbance estimate into the
steady state that cancels it; the MPC (flight.mpc) then predicts with x+ = A x + B u + B_d d,
tracks the reference shifted by the target's angles and weighs rotor speeds against the
target's. Constant wind or mass errors then leave no steady payload offset.
"""

from __future__ import annotations

import numpy as np

from flight.mpc import ControlResult, MpcController
from flight.observer import DisturbanceObserver
from flight.target import SteadyStateTarget


class OffsetFreeMpc:
    """Same call as MpcController.solve: ``solve(x (26,), x_ref (N+1, 26), u_prev (8,))``."""

    def __init__(
        self, mpc: MpcController, observer: DisturbanceObserver, target: SteadyStateTarget,
        u_trim,
    ):  # fmt: skip
        self.mpc = mpc
        self.observer = observer
        self.target = target
        self.horizon = mpc.horizon
        self._u_trim = np.asarray(u_trim, float)

    def reset(self) -> None:
        """Forget the disturbance estimate (a new flight)."""
        self.observer.reset()

    def predict(self, x, u, duration_s: float) -> np.ndarray:
        """The state ``duration_s`` after ``x`` with ``u`` held, on this MPC's model with the
        current disturbance estimate (the real-time prediction: flight.rt_schedule)."""
        return self.observer.predict(x, u, duration_s)

    def solve(self, x, x_ref, u_prev) -> ControlResult:
        d = self.observer.update(x, u_prev)
        dx_target, du_target = self.target.solve(d)
        return self.mpc.solve(
            x,
            np.asarray(x_ref, float) + dx_target,
            u_prev,
            disturbance=self.observer.model_disturbance(),
            u_target=self._u_trim + du_target,
        )
