"""The real-time loop's decisions, pure: per :data:`~sim.case.REALTIME_SLICE_S` slice of
wall time, which commands take effect, whether the ESCs time out, what is integrated and
what goes out. The caller paces the slices on the wall clock and sends the effects
(:mod:`sim.case`) in order.

A command takes effect at its ``time_usec`` (sim time; held until then), or at once when
that time has passed (counted late; the 1st, 10th and every 100th reported); the first
armed command starts the physics at once. A running flight without a command for
``esc_timeout_s`` (wall) stops its rotors, as real ESCs do. The state goes out every
``1 / state_rate_hz``, the truth every 8 samples at ``truth_rate_hz``.
"""

from __future__ import annotations

import numpy as np

from messages.dialect import mavlink as mav
from sim.case import REALTIME_SLICE_S, Effect, SimCase, Text
from sim.pacing import PendingCommands, late_report_due


class RealtimeGate:
    """The real-time loop's state between slices: the commands waiting for their sim time,
    the wall time (s) of the last one, whether the ESC timeout was reported, the slice count."""

    def __init__(self) -> None:
        self.pending = PendingCommands()
        self.last_command_wall: float | None = None
        self.warned = False
        self.slice_index = 0

    def parked(self) -> None:
        """After a RESET / LOAD_CASE: no command waits, none was heard."""
        self.pending, self.last_command_wall, self.warned = PendingCommands(), None, False

    def command(
        self, case: SimCase, msg, rotor_speed_max: float, now_us: int, wall_s: float
    ) -> list[Effect]:
        """HIL_ACTUATOR_CONTROLS heard at wall time ``wall_s``, sim time ``now_us``: held for
        its time (the first, while WAITING, at once); commands back after an ESC timeout are
        reported."""
        omega, effects = case.accept(msg, rotor_speed_max)
        if omega is None:
            return effects
        self.last_command_wall = wall_s
        self.pending.add(msg.time_usec, omega, now_us, case.status == mav.TANDEM_SIM_STATUS_WAITING)
        if self.warned:
            effects.append(Text(mav.MAV_SEVERITY_NOTICE, "sim: commands back"))
            self.warned = False
        return effects

    def apply_due(self, case: SimCase, now_us: int) -> list[Effect]:
        """The commands due at sim time ``now_us`` applied in time order (running from the first)."""
        effects: list[Effect] = []
        for apply_us, omega, late in self.pending.due(now_us):
            if late and late_report_due(self.pending.late):
                effects.append(
                    Text(
                        mav.MAV_SEVERITY_WARNING,
                        f"sim: command for t={apply_us * 1e-6:.2f}s came "
                        f"{(now_us - apply_us) * 1e-3:.0f} ms late "
                        f"({self.pending.late} late so far)",
                    )
                )
            case.plant.set_rotor_speeds(omega)
            case.status = mav.TANDEM_SIM_STATUS_RUNNING
        case.late_commands = self.pending.late
        return effects

    def run_slice(self, case: SimCase, wall_s: float) -> list[Effect]:
        """A running flight's slice at wall time ``wall_s``: the ESC timeout (rotors stopped,
        reported once), the integration, its sensor frames at once, its truth."""
        if case.status != mav.TANDEM_SIM_STATUS_RUNNING:
            return []
        effects: list[Effect] = []
        esc_timeout_s = case.node_cfg.esc_timeout_s
        last = self.last_command_wall
        if last is not None and wall_s - last > esc_timeout_s and not self.warned:
            case.plant.set_rotor_speeds(np.zeros(len(case.plant.state().rotor_speed)))
            text = (
                f"sim: ESC timeout: no rotor command for {esc_timeout_s:.1f}s "
                "(flight controller lost): rotors stopped"
            )
            effects.append(Text(mav.MAV_SEVERITY_CRITICAL, text))
            self.warned = True
        effects += case.integrate(None, REALTIME_SLICE_S)[1]
        effects += case.sensor_frames()
        slices_per_truth = max(1, round(case.truth_period_s / REALTIME_SLICE_S))
        return effects + case.realtime_truth(slices_per_truth)

    def end_slice(self, case: SimCase) -> list[Effect]:
        """The slice is over: every ``1 / state_rate_hz`` the state (a running flight's next tick)."""
        self.slice_index += 1
        slices_per_state = max(1, round(1.0 / (case.node_cfg.state_rate_hz * REALTIME_SLICE_S)))
        if self.slice_index % slices_per_state != 0:
            return []
        if case.status == mav.TANDEM_SIM_STATUS_RUNNING:
            case.tick += 1
        return case.state_frames()
