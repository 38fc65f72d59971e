"""The mission lifecycle the bridge keeps for its UDP clients. Pure: no bus, no sockets, no clock.

What the fc last reported (armed, TANDEM_MODE), the client mission the fc flies (uploaded and
started, paused and resumed, complete, its final LAND), a mission selected while disarmed
(starts on arming), OFFBOARD, a LAND the fc accepted, and the AUTO.TAKEOFF / AUTO.RTL sequence
being flown. The shell (bridge/node.py) turns bus and UDP messages into these events and acts
on what they return; times are the simulator's (s), passed in. World frame z up, m.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from bridge import px4
from bridge.auto_modes import AutoSequence
from bridge.mission_plan import MissionProgress, TimedPlan
from messages.dialect import mavlink as mav
from messages.vocabulary import Mode


@dataclass
class RunningPlan:
    """A client mission the fc was given: the plan, the client items reached so far."""

    plan: TimedPlan
    progress: MissionProgress
    t0_s: float | None = None  # sim time the fc started flying it (None: not yet)
    paused: bool = False
    landed: bool = False  # its final LAND was handed to the fc


class AutoStep(enum.Enum):
    """What the shell does after an fc report during an AUTO sequence."""

    NONE = "none"  # nothing (no sequence, or it goes on; or it ended quietly)
    SHORT = "short"  # it ended short of its target: say so (STATUSTEXT)
    NEXT = "next"  # fly to the next target (``Lifecycle.auto.target``)
    LAND = "land"  # the last step of AUTO.RTL: the fc's land


@dataclass(frozen=True)
class AutoNext:
    """An AUTO step and the sequence it belongs to (None with NONE)."""

    step: AutoStep
    sequence: AutoSequence | None = None


NO_AUTO = AutoNext(AutoStep.NONE)


@dataclass(frozen=True)
class Progress:
    """A state's effect on the running mission: the items it reached (MISSION_ITEM_REACHED),
    whether MISSION_CURRENT may have changed, whether the final LAND goes to the fc now."""

    reached: tuple[int, ...]
    changed: bool
    land: bool


NO_PROGRESS = Progress((), False, False)


@dataclass(frozen=True)
class MissionCurrent:
    """MISSION_CURRENT's fields: ``seq`` of ``total`` items, ``state`` a MISSION_STATE."""

    seq: int
    total: int
    state: int


class Lifecycle:
    """The fc's reported state and the client mission, OFFBOARD, LAND and AUTO flags.

    ``end_slack_s``: a mission left within this of its reference's end counts as ended, not
    paused (the fc ends it on its own tick, up to a period and a command lead after the state
    the bridge saw)."""

    def __init__(self, end_slack_s: float) -> None:
        self.end_slack_s = end_slack_s
        self.armed = False
        self.mode: int = Mode.STANDBY  # the fc's TANDEM_MODE (a Mode, or a value it does not know)
        # sim time the mode was first reported at (a status's tick, a HEARTBEAT's latest state)
        self.mode_since_s = float("-inf")
        self.mission_selected = False  # MISSION chosen while disarmed
        self.running: RunningPlan | None = None
        self.resume_seq = 0  # the item a (re)start flies first
        self.offboard = False
        self.landing = False  # a LAND the fc accepted, until disarmed or another mode
        self.auto: AutoSequence | None = None  # AUTO.TAKEOFF / AUTO.RTL being flown

    # ------------------------------------------------------------------ reports
    def reported_mode(self) -> px4.Px4Mode:
        """The PX4 mode clients are told."""
        return px4.reported_mode(
            self.mode,
            self.armed,
            self.offboard,
            self.mission_selected,
            self.landing,
            None if self.auto is None else self.auto.mode,
        )

    @property
    def flying_mission(self) -> bool:
        """The fc flies the running mission now (not paused, in MISSION)."""
        run = self.running
        return run is not None and not run.paused and self.mode == Mode.MISSION

    def mission_current(self, count: int) -> MissionCurrent:
        """MISSION_CURRENT for a stored mission of ``count`` items."""
        run = self.running
        if count == 0:
            return MissionCurrent(0, 0, mav.MISSION_STATE_NO_MISSION)
        if run is None:
            return MissionCurrent(
                min(self.resume_seq, count - 1), count, mav.MISSION_STATE_NOT_STARTED
            )
        seq = run.progress.current_seq
        if run.progress.complete:
            state = mav.MISSION_STATE_COMPLETE
        elif run.paused:
            state, seq = mav.MISSION_STATE_PAUSED, min(self.resume_seq, count - 1)
        elif run.t0_s is None:
            state = mav.MISSION_STATE_NOT_STARTED
        else:
            state = mav.MISSION_STATE_ACTIVE
        return MissionCurrent(seq, count, state)

    # ------------------------------------------------------------------ fc events
    def fc_report(
        self,
        armed: bool,
        mode: int,
        t_s: float | None,
        now_s: float,
        payload_m: np.ndarray | None,
        reach_m: float,
    ) -> AutoNext:
        """The fc's armed state and TANDEM_MODE, reported for sim time ``t_s`` (a controller
        status) or for now (None: a HEARTBEAT or an ACK, which only change the armed state's
        effects on a running mission; its mode changes are taken from the timed status).
        ``now_s``: sim time of the latest state (0 before any); ``payload_m`` (3,) its payload
        (None before any), ``reach_m`` how close an AUTO step's end must be to its target."""
        if t_s is not None and mode != self.mode and t_s < self.mode_since_s:
            # a status from before the mode a HEARTBEAT reported first (they travel on two
            # keys, and Zenoh keeps the order per key only): stale, not a change
            return NO_AUTO
        if mode != self.mode:
            self.mode_since_s = now_s if t_s is None else t_s
        run = self.running
        if armed and not self.armed:
            if run is not None and run.t0_s is None and self.mission_selected:
                run.t0_s = now_s  # a mission selected while disarmed starts on arming
            self.mission_selected = False
        if not armed:
            self.offboard = False
            self.landing = False
            self.auto = None
            if self.armed and run is not None and run.t0_s is not None:
                run.paused = True
                self.resume_seq = run.progress.current_seq
        self.armed = armed
        previous, self.mode = self.mode, mode
        step = NO_AUTO
        if self.auto is not None:  # a HEARTBEAT or a status: whichever shows the change first
            step = self._auto_status(previous, mode, payload_m, reach_m)
        if run is None or t_s is None or run.paused:
            return step
        if run.t0_s is None:
            if mode == Mode.MISSION and previous != Mode.MISSION:
                run.t0_s = t_s  # started by someone else's arming
            return step
        if mode == Mode.MISSION or t_s < run.t0_s:
            return step  # flying it, or a report from before the start
        # the reference ended if it was that close to its end
        duration = run.plan.times_s[-1] - run.plan.times_s[0]
        if t_s - run.t0_s < duration - self.end_slack_s:
            run.paused = True
            self.resume_seq = run.progress.current_seq
        return step

    def _auto_status(
        self, previous: int, mode: int, payload_m: np.ndarray | None, reach_m: float
    ) -> AutoNext:
        """The fc's mode changed during an AUTO sequence: a GOTO that ended (HOLD) at its
        target starts the next step; any other end of it ends the sequence."""
        seq = self.auto
        if seq is None or seq.target is None or previous != Mode.GOTO or mode == Mode.GOTO:
            return NO_AUTO
        if mode != Mode.HOLD or payload_m is None:
            self.auto = None
            return NO_AUTO
        if not seq.reached(payload_m, reach_m):
            self.auto = None
            return AutoNext(AutoStep.SHORT, seq)
        seq.step += 1
        if seq.target is not None:
            self.setpoint_sent()
            return AutoNext(AutoStep.NEXT, seq)
        if seq.land_at_end:
            return AutoNext(AutoStep.LAND, seq)
        self.auto = None  # taken off: AUTO.LOITER
        return NO_AUTO

    def command_accepted(self, command: int, params: tuple) -> None:
        """The fc accepted a client's COMMAND_LONG (an arm or disarm also reports the armed
        state: :meth:`fc_report`)."""
        if command == mav.MAV_CMD_NAV_LAND:
            self.landing, self.offboard = True, False
        elif command == mav.MAV_CMD_DO_SET_MODE:
            self.landing = False
            if round(params[1]) == Mode.HOLD:
                self.offboard = False
                self.mission_selected = False

    # ------------------------------------------------------------------ missions
    def mission_replaced(self) -> None:
        """A client uploaded (or cleared) its mission: nothing of the old one runs."""
        self.running = None
        self.resume_seq = 0
        self.mission_selected = False

    def mission_started(self, plan: TimedPlan, count: int, first_seq: int, now_s: float) -> None:
        """The fc took ``plan`` (of a ``count``-item mission, from ``first_seq``) and selected
        MISSION, at sim time ``now_s`` (the latest state's): flown now if armed, else on
        arming."""
        self.offboard = False
        run = RunningPlan(plan, MissionProgress(plan, count, first_seq))
        if self.armed:  # the fc started it on the state it had: about the latest
            run.t0_s = now_s
            # the ACK says the fc is in MISSION now; its timed status shows it a tick later,
            # and a MISSION_SET_CURRENT meanwhile must find it flying
            self.mode = Mode.MISSION
        else:
            self.mission_selected = True  # starts on arming
        self.running = run
        self.landing = False
        self.resume_seq = first_seq

    def replan(self) -> int:
        """Pause the flying mission to start it again from where the payload is; returns the
        item it is flying to."""
        run = self.running
        assert run is not None
        run.paused = True
        return run.progress.current_seq

    def select_item(self, seq: int) -> None:
        """MISSION_SET_CURRENT while not flying the mission: its next start is at ``seq``."""
        self.resume_seq = seq

    def progress(self, t_s: float, payload_m: np.ndarray) -> Progress:
        """A simulator state at sim time ``t_s`` with the payload at ``payload_m`` (3,)."""
        run = self.running
        if run is None or run.t0_s is None or run.paused:
            return NO_PROGRESS
        before = run.progress.current_seq
        reached = tuple(run.progress.update(t_s - run.t0_s, payload_m))
        land = False
        changed = run.progress.current_seq != before or run.progress.complete
        if changed and run.progress.complete:
            self.resume_seq = 0
            if run.plan.land_at_end and not run.landed:
                run.landed = land = True
        return Progress(reached, changed, land)

    # ------------------------------------------------------------------ go-tos
    def setpoint_sent(self) -> None:
        """A go-to target went to the fc: no LAND any more, and a mission left for it resumes
        from its current item."""
        self.landing = False
        run = self.running
        if run is not None and not run.progress.complete:
            run.paused = True
            self.resume_seq = run.progress.current_seq

    def offboard_started(self) -> None:
        self.offboard = True
        self.mission_selected = False

    def offboard_ended(self) -> None:
        """A go-to, a HOLD, or the setpoint stream lost: no longer OFFBOARD."""
        self.offboard = False

    def auto_started(self, sequence: AutoSequence) -> None:
        """An AUTO.TAKEOFF / AUTO.RTL is flown (its first go-to sent, or its land)."""
        self.auto = sequence

    def auto_ended(self) -> None:
        """A client's own command (or a failsafe's LAND, or a refused land) ends it."""
        self.auto = None
