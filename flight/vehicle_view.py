"""What tandem-fc knows of its vehicle between messages: the latest state, the simulator's
status, home, the failsafes, whether the motors are held off and when the ground was last
heard. A mutable record with the queries the parts need (pure: no bus, no clock read).
World frame z up, m; sim s; wall (monotonic) s."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flight.commands import VehicleContext
from flight.failsafes import Failsafes
from flight.state_intake import ReceivedState
from messages.dialect import mavlink as mav

AIRBORNE = (mav.TANDEM_SIM_STATUS_RUNNING, mav.TANDEM_SIM_STATUS_PAUSED)


@dataclass
class VehicleView:
    """``last_state`` (None before the first), the simulator's ``sim_status``, ``home_m``
    (3,) (the payload parked, WAITING: LAND's goal; None before), the active ``failsafes``,
    ``motors_off_output`` (a forced disarm in flight: motors-off commands while airborne),
    ``gcs_rx_s`` (the ground's last HEARTBEAT; None: never heard)."""

    last_state: ReceivedState | None = None
    sim_status: int = mav.TANDEM_SIM_STATUS_WAITING
    home_m: np.ndarray | None = None
    failsafes: Failsafes = field(default_factory=Failsafes)
    motors_off_output: bool = False
    gcs_rx_s: float | None = None

    def set_failsafe(self, flag: int, active: bool) -> bool:
        """Raise or clear one failsafe; True if that changed it."""
        self.failsafes, changed = self.failsafes.set(flag, active)
        return changed

    def payload_m(self) -> np.ndarray:
        """The latest state's payload position (3,) m (the origin before one)."""
        return np.zeros(3) if self.last_state is None else self.last_state.sim.payload_pos

    def sim_time_s(self) -> float:
        return 0.0 if self.last_state is None else self.last_state.sim.time_s

    def where(self) -> tuple[np.ndarray, float]:
        """(the payload position (3,) m, the sim time s) of the latest state."""
        return self.payload_m(), self.sim_time_s()

    def airborne(self) -> bool:
        """The simulator is running or paused (physics started)."""
        return self.sim_status in AIRBORNE

    def motors_cut(self) -> bool:
        """Motors-off commands are due (a forced disarm, the vehicle airborne)."""
        return self.motors_off_output and self.airborne()

    def context(self, controller: str, next_tick_s: float | None = None) -> VehicleContext:
        """What a command's outcome depends on besides the commander (``controller``: the
        flying law; ``next_tick_s``: lockstep, the next control tick's sim time). A live
        state: received, finite (an estimate, once the estimator has one), the flight not
        diverged."""
        live = (
            self.last_state is not None
            and self.last_state.finite
            and self.sim_status != mav.TANDEM_SIM_STATUS_DIVERGED
        )
        return VehicleContext(
            payload_pos=self.payload_m(),
            t_s=self.sim_time_s(),
            live_state=live,
            airborne=self.airborne(),
            controller=controller,
            home_m=self.home_m,
            next_tick_s=next_tick_s,
        )
