"""Arming and flight modes of tandem-fc: which payload reference is active, and when.

Pure state machine (no transport): the node feeds it commands and ticks, and maps the
``Verdict`` of each command to a COMMAND_ACK. Times are simulator seconds.

Modes: STANDBY (disarmed), HOLD (hover with the payload where HOLD began), MISSION (fly the
uploaded mission, then HOLD at its end), GOTO (a blended move to a point, then HOLD).
Selecting MISSION while disarmed is accepted and takes effect on arming, so a mission
flown from the ground starts exactly at the first armed tick (deterministic in lockstep).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.reference import GotoReference, HoldReference, MissionReference, Shifted
from messages.vocabulary import Mode


@dataclass(frozen=True)
class Verdict:
    """Outcome of a command: ``accepted`` or not, ``denied`` (refused in this state) vs invalid;
    ``unchanged``: accepted, and nothing changed (a repeated go-to target)."""

    accepted: bool
    text: str
    denied: bool = False
    unchanged: bool = False


ACCEPTED = Verdict(True, "")


@dataclass(frozen=True)
class ModeChange:
    """A tick's end-of-reference transition: its ``text``; ``park``: a landing ended, the
    simulator is asked to park the vehicle."""

    text: str
    park: bool = False


SAME_TARGET_M = 1e-3  # m: go-to targets closer than this are the same


class Commander:
    """Holds armed state, mode, the uploaded mission and the active reference."""

    def __init__(self, goto_speed_m_s: float):
        self.goto_speed_m_s = goto_speed_m_s
        self.armed = False
        self.mode = Mode.STANDBY
        self.mission: MissionReference | None = None
        self.mission_pending = False  # MISSION selected while disarmed
        self.reference = None
        self.reference_start_s = 0.0
        self.landing = False  # the GOTO is a landing: disarm at its end

    # ------------------------------------------------------------------ commands
    def land(self, home_m, payload_position, t_s: float) -> Verdict:
        """Fly the payload back to ``home_m`` (the sim's initial pose), then disarm."""
        if not self.armed:
            return Verdict(False, "LAND needs an armed vehicle", denied=True)
        if home_m is None:
            return Verdict(False, "LAND: the simulator's initial pose is not known", denied=True)
        start = self._current_reference_position(payload_position, t_s)
        self.mode = Mode.GOTO
        self.reference = GotoReference(start, np.asarray(home_m, float), self.goto_speed_m_s)
        self.reference_start_s = t_s
        self.landing = True
        return Verdict(True, f"LAND: back to the start pose in {self.reference.duration_s:.0f}s")

    def reset(self) -> Verdict:
        """Disarmed, no mission, no landing (the simulator parks on its own command)."""
        self.armed = False
        self.mode = Mode.STANDBY
        self.mission = None
        self.mission_pending = False
        self.reference = None
        self.landing = False
        return Verdict(True, "reset: disarmed, mission cleared")

    def arm(self, payload_position, t_s: float) -> Verdict:
        if self.armed:
            return ACCEPTED
        self.armed = True
        if self.mission_pending and self.mission is not None:
            self._start_mission(t_s)
        else:
            self._hold(payload_position, t_s)
        return ACCEPTED

    def disarm(self, force: bool, airborne: bool) -> Verdict:
        if not self.armed:
            self.mission_pending = False
            return ACCEPTED
        if airborne and not force:
            return Verdict(False, "disarm refused in flight (use force)", denied=True)
        self.armed = False
        self.mode = Mode.STANDBY
        self.mission_pending = False
        self.reference = None
        return ACCEPTED

    def hold(self, payload_position, t_s: float) -> Verdict:
        if not self.armed:  # as PX4: accepted, and a mission selected to start on arm is not
            pending, self.mission_pending = self.mission_pending, False
            return Verdict(True, "pending mission cleared" if pending else "")
        self._hold(payload_position, t_s)
        return ACCEPTED

    def start_mission(self, t_s: float) -> Verdict:
        if self.mission is None:
            return Verdict(False, "no mission uploaded", denied=True)
        if not self.armed:
            self.mission_pending = True
            return Verdict(True, "mission selected: starts on arm")
        if self.mode == Mode.MISSION:
            return ACCEPTED  # a retried command must not restart a running mission
        self._start_mission(t_s)
        return ACCEPTED

    def goto(self, target_m, payload_position, t_s: float) -> Verdict:
        if not self.armed:
            return Verdict(False, "GOTO needs an armed vehicle: arm first", denied=True)
        target = np.asarray(target_m, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            return Verdict(False, "GOTO target must be three finite numbers")
        self.landing = False  # a new target ends a landing
        if self.mode == Mode.GOTO and np.allclose(
            self.reference.target_m, target, rtol=0.0, atol=SAME_TARGET_M
        ):
            return Verdict(True, "", unchanged=True)  # a repeated setpoint: the move goes on
        start = self._current_reference_position(payload_position, t_s)
        self.mode = Mode.GOTO
        self.reference = GotoReference(start, target, self.goto_speed_m_s)
        self.reference_start_s = t_s
        return ACCEPTED

    def set_mission(self, mission: MissionReference, t_s: float) -> None:
        """Replace the stored mission (only called once an upload was fully accepted).

        A running mission is gone with it: the vehicle holds where its reference was."""
        if self.mode == Mode.MISSION:
            self._hold(self._current_reference_position(None, t_s), t_s)
        self.mission = mission

    # -------------------------------------------------------------------- ticks
    def reference_sample(self, t_s: float):
        """``sample(t_abs_s) -> (position, velocity)`` of the active reference in sim time."""
        return Shifted(self.reference, self.reference_start_s)

    def on_tick(self, payload_position, t_s: float) -> ModeChange | None:
        """Advance end-of-reference transitions; the change, when the mode changed."""
        if self.mode in (Mode.MISSION, Mode.GOTO):
            if t_s - self.reference_start_s >= self.reference.duration_s:
                finished = self.mode.name
                end_point, _ = self.reference.sample(self.reference.duration_s)
                if self.landing:
                    self.landing, self.armed = False, False
                    self.mode, self.reference = Mode.STANDBY, None
                    return ModeChange("LAND complete: disarmed, the simulator parks", park=True)
                self.mode = Mode.HOLD
                self.reference = HoldReference(end_point)
                self.reference_start_s = t_s
                return ModeChange(f"{finished} complete: HOLD")
        return None

    def fall_back_to_hold(self, payload_position, t_s: float) -> bool:
        """Failsafe (GCS lost, states too late): a running mission falls back to HOLD.
        Returns True if it acted."""
        if self.mode == Mode.MISSION:
            self._hold(payload_position, t_s)
            return True
        return False

    def reference_position(self, payload_position, t_s: float) -> np.ndarray:
        """Where the active reference is at ``t_s`` (the payload's position without one): the
        start of a new go-to."""
        return self._current_reference_position(payload_position, t_s)

    # ------------------------------------------------------------------ helpers
    def _hold(self, payload_position, t_s: float) -> None:
        self.landing = False
        self.mode = Mode.HOLD
        self.reference = HoldReference(payload_position)
        self.reference_start_s = t_s

    def _start_mission(self, t_s: float) -> None:
        self.landing = False
        self.mode = Mode.MISSION
        self.mission_pending = False
        self.reference = self.mission
        self.reference_start_s = t_s

    def _current_reference_position(self, payload_position, t_s: float) -> np.ndarray:
        if self.reference is None:
            return np.asarray(payload_position, dtype=float)
        return self.reference.sample(t_s - self.reference_start_s)[0]
