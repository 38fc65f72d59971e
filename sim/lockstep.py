"""The lockstep loop's decisions, pure: what the simulator does with each thing it hears
(a command, a wake-up, 50 ms of nothing), when it pauses, re-publishes or steps, and what
goes out per step. The caller reads the clock, waits, and sends the effects
(:mod:`sim.case`) in order.

The state of step k is published and the next actuator period integrated only once the
command answering step k (its ``time_usec``) arrives; a command missing for
``command_timeout_s`` pauses the flight (reported; the state is re-published every
:data:`IDLE_REPUBLISH_S` so a restarted controller picks it up). The pace: ``speed_factor``
while the fc flies a mission, ``idle_speed_factor`` otherwise, capped by a client
(:mod:`sim.pacing`).
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from common.timing import TimingConfig
from messages.dialect import mavlink as mav
from sim.case import Effect, SimCase, Text
from sim.pacing import LockstepPacer
from sim.plant import TruthSamples

IDLE_REPUBLISH_S = 0.2  # wall-clock period of state re-publication while waiting or paused
COMMAND_POLL_S = 0.05  # wall s: a loop turn without a command (truth flushed, timeout checked)


class Wake(Enum):
    """What, besides commands, wakes the lockstep loop through its command queue."""

    FC_CHANGED = "the fc's mode or arming changed"
    PARK = "a RESET or LOAD_CASE"


class LockstepGate:
    """The lockstep loop's state between turns: when a command was last waited for and the
    state last published (wall s), and the two pacers (mission, idle)."""

    def __init__(self, timing: TimingConfig, now_s: float):
        self.actuator_period_s = timing.actuator_period_s
        self.pacers = {  # mission pace / idle pace when no mission runs
            True: LockstepPacer(timing.speed_factor),
            False: LockstepPacer(timing.idle_speed_factor),
        }
        self.waited_since = self.last_publish = now_s

    def published(self, now_s: float) -> None:
        """A state went out at ``now_s`` that a command is to answer (a step's, a parked one)."""
        self.waited_since = self.last_publish = now_s

    def idle(self, case: SimCase, now_s: float) -> list[Effect]:
        """No command for :data:`COMMAND_POLL_S`: the buffered truth (nothing waits on a
        command), a pause when a running flight's command is overdue, the state again every
        :data:`IDLE_REPUBLISH_S`."""
        effects = case.flush_truth()
        timeout = case.node_cfg.command_timeout_s
        if case.status == mav.TANDEM_SIM_STATUS_RUNNING and now_s - self.waited_since > timeout:
            case.status = mav.TANDEM_SIM_STATUS_PAUSED
            text = f"sim: no command for tick {case.tick} in {timeout:.1f}s: paused"
            effects.append(Text(mav.MAV_SEVERITY_ERROR, text))
        if now_s - self.last_publish > IDLE_REPUBLISH_S:
            effects += case.state_frames()
            self.last_publish = now_s
        return effects

    def fc_changed(self, case: SimCase, now_s: float) -> list[Effect]:
        """The fc changed mode or arming (e.g. armed): the state to answer goes out again at
        once, unless a flight runs (its next state is on its way)."""
        if case.status == mav.TANDEM_SIM_STATUS_RUNNING:
            return []
        self.last_publish = now_s
        return case.state_frames()

    def command(
        self, case: SimCase, msg, rotor_speed_max: float
    ) -> tuple[np.ndarray | None, list[Effect]]:
        """HIL_ACTUATOR_CONTROLS: the rotor speeds (8,) rad/s to step with, or None (a stale
        command, answering no published state, counted; or one :meth:`SimCase.accept`
        ignores). Commands back after a pause are reported and pace from here (no catching up
        for the pause)."""
        if msg.time_usec != case.time_us:
            case.stale_commands += 1
            return None, []
        omega, effects = case.accept(msg, rotor_speed_max)
        if omega is None:
            return None, effects
        if case.status == mav.TANDEM_SIM_STATUS_PAUSED:
            effects.append(Text(mav.MAV_SEVERITY_NOTICE, f"sim: commands back at tick {case.tick}"))
            for pacer in self.pacers.values():
                pacer.reanchor()
        case.status = mav.TANDEM_SIM_STATUS_RUNNING
        return omega, effects

    def set_cap(self, cap: float) -> str | None:
        """A client's pace cap (0: none) on both pacers; a log line when it changed."""
        if cap == self.pacers[True].cap:
            return None
        for pacer in self.pacers.values():
            pacer.set_cap(cap)
        if cap > 0:
            return f"sim: lockstep paced at most {cap:g}x the wall clock (a MAVLink client)"
        return "sim: lockstep pace cap lifted"

    def step(
        self, case: SimCase, omega: np.ndarray, mission: bool, now_s: float
    ) -> tuple[LockstepPacer, TruthSamples | None, list[Effect]]:
        """One actuator period at ``omega`` from wall time ``now_s``: the pacer that holds its
        state (the other pace restarts from now when used), the period's truth samples (for
        :meth:`frames`), the effects of a divergence."""
        pacer = self.pacers[mission]
        self.pacers[not mission].reanchor()
        pacer.step_started(now_s, case.plant.time_s)
        samples, effects = case.integrate(omega, self.actuator_period_s)
        case.tick += 1
        return pacer, samples, effects

    def frames(self, case: SimCase, samples: TruthSamples | None, mission: bool) -> list[Effect]:
        """A step's frames once its pace lets them out: (with sensors) its IMU and mocap
        frames, the tick, the state; then its truth (in a mission whole frames only, else
        every tick's at once)."""
        return case.sensor_frames() + case.state_frames() + case.add_truth(samples, mission)
