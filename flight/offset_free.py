"""Offset-free MPC: the MPC with an estimated disturbance in its model and a matching target.

Each tick: the observer (flight.observer) folds in the new state and the input applied
over the last period; the target (flight.target) turns the disturbance estimate into the
steady state that cancels it; the MPC (flight.mpc) then predicts with x+ = A x + B u + B_d d,
tracks the reference shifted by the target's angles and weighs rotor speeds against the
target's. Constant wind or mass errors then leave no steady payload offset.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flight.mpc import ControlResult, MpcController
from flight.observer import DisturbanceObserver
from flight.target import SteadyStateTarget


class OffsetFreeMpc:
    """Same call as MpcController.solve: ``solve(x (26,), x_ref (N+1, 26), u_prev (8,))``;
    ``x_plan`` (26,): plan from this state instead of ``x`` (the inner loop's tube nominal;
    the observer still learns from the measured ``x``); ``learn`` False: the observer does
    not (the real-time fc folds in its measured states itself: ``observer.observe``)."""

    def __init__(
        self, mpc: MpcController, observer: DisturbanceObserver, target: SteadyStateTarget,
        u_trim,
    ):  # fmt: skip
        self.mpc = mpc
        self.observer = observer
        self.target = target
        self.horizon = mpc.horizon
        self._u_trim = np.asarray(u_trim, float)
        self._A = np.asarray(observer.model.A)

    def reset(self) -> None:
        """Forget the disturbance estimate and the safety rows' trajectory (a new flight)."""
        self.observer.reset()
        self.mpc.forget_trajectory()

    def predict(self, x, u, duration_s: float) -> np.ndarray:
        """The state ``duration_s`` after ``x`` with ``u`` held, on this MPC's model with the
        current disturbance estimate (the real-time prediction: flight.rt_schedule)."""
        return self.observer.predict(x, u, duration_s)

    def solve(self, x, x_ref, u_prev, x_plan=None, learn: bool = True) -> ControlResult:
        d = self.observer.update(x, u_prev) if learn else self.observer.estimate
        dx_target, du_target = self.target.solve(d)
        disturbance = self.observer.model_disturbance()
        if x_plan is not None:
            x = x_plan
        shift = self.target.excess
        if not np.any(shift):
            return self.mpc.solve(
                x,
                np.asarray(x_ref, float) + dx_target,
                u_prev,
                disturbance=disturbance,
                u_target=self._u_trim + du_target,
            )
        # a rest point outside the cable-angle bands (flight.target): the QP in coordinates
        # x' = x - shift, so that its bands move by the excess (x'+ = A x' + B u + d')
        result = self.mpc.solve(
            np.asarray(x, float) - shift,
            np.asarray(x_ref, float) + dx_target - shift,
            u_prev,
            disturbance=disturbance + self._A @ shift - shift,
            u_target=self._u_trim + du_target,
            shift=shift,
        )
        if result.predicted_states is not None:
            result = dataclasses.replace(result, predicted_states=result.predicted_states + shift)
        return result
