"""Which HIL_ACTUATOR_CONTROLS the simulator acts on, and the rotor speeds they ask for.

Pure (no transport). controls[0..7] = rotor speed / rotor_speed_max in [0, 1]; the armed flag
is MAV_MODE_FLAG_SAFETY_ARMED in ``mode``; a disarmed command means motors off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from messages.dialect import mavlink as mav

ARMED_FLAG = mav.MAV_MODE_FLAG_SAFETY_ARMED
CONTROL_TOLERANCE = 1e-6  # |controls| up to 1 + this are accepted (and clipped)


@dataclass(frozen=True)
class Acceptance:
    """``rotor_speed`` (8,) rad/s to apply, or None: ignored, or ``rejected`` (unusable:
    non-finite or out of range, to be counted and reported)."""

    rotor_speed: np.ndarray | None
    rejected: bool = False
    stale: bool = False  # answers a state from before the park (to be counted, not applied)


IGNORED = Acceptance(None)
REJECTED = Acceptance(None, rejected=True)
STALE = Acceptance(None, stale=True)


def accept_command(
    sim_status: int, controls, mode: int, rotor_speed_max: float, stamped_now: bool = True
) -> Acceptance:
    """The rotor speeds a command asks for, given the simulator's status: ignored after
    divergence and, before the physics started, unless armed and ``stamped_now`` (its
    time_usec is the parked state's: the fc's first command answers that state so; an armed
    command from before a reset, sent before the fc heard of it, must not start the physics)."""
    if sim_status == mav.TANDEM_SIM_STATUS_DIVERGED:
        return IGNORED
    if sim_status == mav.TANDEM_SIM_STATUS_WAITING and not mode & ARMED_FLAG:
        return IGNORED
    if sim_status == mav.TANDEM_SIM_STATUS_WAITING and not stamped_now:
        return STALE
    c = np.asarray(controls[:8], dtype=float)
    if not np.all(np.isfinite(c)) or np.any(np.abs(c) > 1.0 + CONTROL_TOLERANCE):
        return REJECTED
    if not mode & ARMED_FLAG:
        return Acceptance(np.zeros(8))  # disarmed output: motors off
    return Acceptance(np.clip(c, 0.0, 1.0) * rotor_speed_max)


@dataclass(frozen=True)
class ResetRequest:
    """MAV_CMD_TANDEM_RESET: park at the initial pose; ``sender`` (sysid, compid) gets the ack."""

    sender: tuple[int, int]


@dataclass(frozen=True)
class LoadCaseRequest:
    """MAV_CMD_TANDEM_LOAD_CASE: re-read sim.toml (a campaign case's), build its plant, sensor
    models and seeds, park; ``sender`` (sysid, compid) gets the ack."""

    sender: tuple[int, int]


@dataclass(frozen=True)
class MessageRequest:
    """MAV_CMD_REQUEST_MESSAGE for message id ``message_id`` (param1), from ``sender``."""

    message_id: float
    sender: tuple[int, int]


@dataclass(frozen=True)
class PaceRequest:
    """MAV_CMD_TANDEM_SET_PACE: lockstep at most ``pace`` x wall clock (0: lift the cap) for
    ``lease_s`` s, from ``sender``."""

    pace: float
    lease_s: float
    sender: tuple[int, int]

    def error(self) -> str | None:
        """Why the request is refused, or None."""
        if not (self.pace == 0 or 1 <= self.pace < float("inf")):
            return f"pace {self.pace} must be 0 (no cap) or at least 1"
        if not 0 < self.lease_s <= 60:
            return f"lease {self.lease_s} s must be in (0, 60]"
        return None


def decode_sim_command(
    msg, sysid: int, compid: int
) -> ResetRequest | LoadCaseRequest | MessageRequest | PaceRequest | None:
    """The request a COMMAND_LONG makes of the simulator (sysid, compid), or None when it is
    addressed elsewhere or is no command the simulator takes."""
    if (msg.target_system, msg.target_component) != (sysid, compid):
        return None
    sender = (msg.get_srcSystem(), msg.get_srcComponent())
    if msg.command == mav.MAV_CMD_TANDEM_RESET:
        return ResetRequest(sender)
    if msg.command == mav.MAV_CMD_TANDEM_LOAD_CASE:
        return LoadCaseRequest(sender)
    if msg.command == mav.MAV_CMD_REQUEST_MESSAGE:
        return MessageRequest(msg.param1, sender)
    if msg.command == mav.MAV_CMD_TANDEM_SET_PACE:
        return PaceRequest(msg.param1, msg.param2, sender)
    return None
