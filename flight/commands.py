"""COMMAND_LONG for tandem-fc: decoding into typed requests, and carrying them out.

Pure (no transport): :func:`decode_command` turns a COMMAND_LONG addressed to the vehicle into
one request or a :class:`Refusal`; :func:`execute` applies a request to the
:class:`~flight.commander.Commander` and returns the COMMAND_ACK result and what the node must
change. Times are simulator seconds, positions world z up (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.commander import Commander, Mode, Verdict
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav

FORCE_DISARM_MAGIC = 21196  # MAVLink's param2 for a forced disarm


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class Disarm:
    force: bool


@dataclass(frozen=True)
class Hold:
    pass


@dataclass(frozen=True)
class StartMission:
    pass


@dataclass(frozen=True)
class SetController:
    name: str  # a key of messages.dialect.CONTROLLER_IDS


Request = Arm | Disarm | Hold | StartMission | SetController


@dataclass(frozen=True)
class Refusal:
    """A command answered without acting: MAV_RESULT ``result``, ``text`` for STATUSTEXT
    ("" for none)."""

    result: int
    text: str = ""


def decode_command(cmd, sysid: int, compid: int, controllers) -> Request | Refusal | None:
    """The request a COMMAND_LONG makes of vehicle (sysid, compid), a Refusal, or None when
    the command is addressed to someone else. ``controllers``: the law names this vehicle has."""
    if cmd.target_system != sysid or cmd.target_component not in (0, compid):
        return None
    params = (cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7)
    if not all(math.isfinite(p) for p in params):
        return Refusal(mav.MAV_RESULT_DENIED, "command with non-finite parameters refused")
    if cmd.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
        if cmd.param1 >= 0.5:
            return Arm()
        return Disarm(force=round(cmd.param2) == FORCE_DISARM_MAGIC)
    if cmd.command == mav.MAV_CMD_DO_SET_MODE:
        wanted = round(cmd.param2)
        if wanted == Mode.HOLD:
            return Hold()
        if wanted == Mode.MISSION:
            return StartMission()
        return Refusal(mav.MAV_RESULT_DENIED, f"mode {wanted} cannot be selected")
    if cmd.command == mav.MAV_CMD_MISSION_START:
        return StartMission()
    if cmd.command == mav.MAV_CMD_TANDEM_SET_CONTROLLER:
        name = CONTROLLER_NAMES.get(round(cmd.param1))
        if name is None or name not in controllers:
            return Refusal(mav.MAV_RESULT_DENIED, f"unknown controller {cmd.param1}")
        return SetController(name)
    return Refusal(mav.MAV_RESULT_UNSUPPORTED)


@dataclass(frozen=True)
class VehicleContext:
    """What a command's outcome depends on besides the commander."""

    payload_pos: np.ndarray  # (3,) m, the latest state's payload position
    t_s: float  # sim time of the latest state, s
    live_state: bool  # a simulator state was received and the flight has not diverged
    airborne: bool  # the simulator is running or paused (physics started)
    controller: str  # the active law


@dataclass(frozen=True)
class Outcome:
    """COMMAND_ACK ``result`` and STATUSTEXT ``text`` of a request, and the node's changes:
    ``controller`` to switch to, ``motors_off_output`` to set (None: unchanged)."""

    result: int
    text: str = ""
    controller: str | None = None
    motors_off_output: bool | None = None


def ack_result(verdict: Verdict) -> int:
    """MAV_RESULT of a commander verdict."""
    if verdict.accepted:
        return mav.MAV_RESULT_ACCEPTED
    return mav.MAV_RESULT_DENIED if verdict.denied else mav.MAV_RESULT_FAILED


def execute(request: Request, commander: Commander, ctx: VehicleContext) -> Outcome:
    """Carry out ``request`` on ``commander``."""
    if isinstance(request, SetController):
        if request.name == ctx.controller:
            return Outcome(mav.MAV_RESULT_ACCEPTED)
        return Outcome(
            mav.MAV_RESULT_ACCEPTED, f"controller {request.name.upper()}", controller=request.name
        )
    motors_off = None
    if isinstance(request, Arm):
        if not ctx.live_state:
            return Outcome(
                mav.MAV_RESULT_TEMPORARILY_REJECTED,
                "arming needs a live, undiverged simulator state",
            )
        verdict = commander.arm(ctx.payload_pos, ctx.t_s)
        if verdict.accepted:
            motors_off = False
    elif isinstance(request, Disarm):
        was_armed = commander.armed
        verdict = commander.disarm(request.force, ctx.airborne)
        if verdict.accepted and was_armed and ctx.airborne:
            motors_off = True
    elif isinstance(request, Hold):
        verdict = commander.hold(ctx.payload_pos, ctx.t_s)
    else:
        verdict = commander.start_mission(ctx.t_s)
    return Outcome(ack_result(verdict), verdict.text, motors_off_output=motors_off)
