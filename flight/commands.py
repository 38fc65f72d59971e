"""COMMAND_LONG for tandem-fc: decoding into typed requests, and carrying them out.

Pure (no transport): :func:`decode_command` turns a COMMAND_LONG addressed to the vehicle into
one request or a :class:`Refusal`; :func:`execute` applies a request to the
:class:`~flight.commander.Commander` and returns the COMMAND_ACK result and what the node must
change. Times are simulator seconds, positions world z up (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from flight.commander import Commander, Verdict
from flight.fence_guard import FenceGuard
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.vocabulary import Mode

FORCE_DISARM_MAGIC = 21196  # MAVLink's param2 for a forced disarm
PX4_MAIN_AUTO, PX4_SUB_LOITER, PX4_SUB_MISSION = 4, 3, 4  # PX4's DO_SET_MODE param2 / param3
USED_PARAMS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: (1,),  # param2 counts only as the force magic
    mav.MAV_CMD_DO_SET_MODE: (2,),  # param3 counts only with PX4's AUTO
    mav.MAV_CMD_MISSION_START: (),
    mav.MAV_CMD_TANDEM_SET_CONTROLLER: (1,),
    mav.MAV_CMD_NAV_LAND: (),
    mav.MAV_CMD_TANDEM_RESET: (),
    mav.MAV_CMD_TANDEM_LOAD_CASE: (),
    mav.MAV_CMD_TANDEM_SET_GEOFENCE: (1, 2, 3),
}
"""The parameters (1-based) each command reads; NaN or inf in any other is accepted."""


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


@dataclass(frozen=True)
class Land:
    """Fly the payload back to the simulator's initial pose, then disarm (the sim parks)."""


@dataclass(frozen=True)
class Reset:
    """Disarm at once and forget mission, landing and failsafes (the sim parks itself)."""


@dataclass(frozen=True)
class RequestStatus:
    """A ground station's MAV_CMD_REQUEST_MESSAGE of the HEARTBEAT: the drop counters and
    the heartbeat at once."""


@dataclass(frozen=True)
class LoadCase:
    """A warm campaign stack's next case: the node is built again from the config files (the
    shell does it, :func:`flight.run.run`), as at a fresh start."""


@dataclass(frozen=True)
class SetGeofence:
    """The uploaded geofence's parameters (PX4's GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST),
    checked and applied by the node's :class:`~flight.fence_guard.FenceGuard`."""

    action: float
    max_hor_dist_m: float
    max_ver_dist_m: float


Request = (
    Arm
    | Disarm
    | Hold
    | StartMission
    | SetController
    | Land
    | Reset
    | LoadCase
    | SetGeofence
    | RequestStatus
)


@dataclass(frozen=True)
class Refusal:
    """A command answered without acting: MAV_RESULT ``result``, ``text`` for STATUSTEXT
    ("" for none)."""

    result: int
    text: str = ""


def decode_command(cmd, sysid: int, compid: int, controllers) -> Request | Refusal | None:
    """The request a COMMAND_LONG or COMMAND_INT makes of vehicle (sysid, compid), a Refusal, or
    None when the command is addressed to someone else. ``controllers``: the law names this
    vehicle has. Only the parameters a command uses must be finite: clients fill the others
    with NaN (MAVSDK does). DO_SET_MODE takes tandem's custom mode (param2 = TANDEM_MODE) and
    PX4's (param2 = 4 AUTO, param3 = 3 LOITER: HOLD, 4 MISSION)."""
    if cmd.target_system != sysid or cmd.target_component not in (0, compid):
        return None
    used = USED_PARAMS.get(cmd.command, ())
    if not all(math.isfinite(getattr(cmd, f"param{i}")) for i in used):
        return Refusal(mav.MAV_RESULT_DENIED, "command with non-finite parameters refused")
    if cmd.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
        if cmd.param1 >= 0.5:
            return Arm()
        force = math.isfinite(cmd.param2) and round(cmd.param2) == FORCE_DISARM_MAGIC
        return Disarm(force=force)
    if cmd.command == mav.MAV_CMD_DO_SET_MODE:
        wanted = round(cmd.param2)
        if wanted == PX4_MAIN_AUTO:
            sub = round(cmd.param3) if math.isfinite(cmd.param3) else None
            if sub == PX4_SUB_LOITER:
                return Hold()
            if sub == PX4_SUB_MISSION:
                return StartMission()
            return Refusal(
                mav.MAV_RESULT_DENIED,
                f"PX4 mode 4/{sub} cannot be selected (4/3 hold, 4/4 mission)",
            )
        if wanted == Mode.HOLD:
            return Hold()
        if wanted == Mode.MISSION:
            return StartMission()
        return Refusal(mav.MAV_RESULT_DENIED, f"mode {wanted} cannot be selected")
    if cmd.command == mav.MAV_CMD_MISSION_START:
        return StartMission()
    if cmd.command == mav.MAV_CMD_NAV_LAND:
        return Land()
    if cmd.command == mav.MAV_CMD_TANDEM_RESET:
        return Reset()
    if cmd.command == mav.MAV_CMD_TANDEM_LOAD_CASE:
        return LoadCase()
    if cmd.command == mav.MAV_CMD_TANDEM_SET_GEOFENCE:
        return SetGeofence(cmd.param1, cmd.param2, cmd.param3)
    if cmd.command == mav.MAV_CMD_TANDEM_SET_CONTROLLER:
        name = CONTROLLER_NAMES.get(round(cmd.param1))
        if name is None or name not in controllers:
            return Refusal(mav.MAV_RESULT_DENIED, f"unknown controller {cmd.param1}")
        return SetController(name)
    if cmd.command == mav.MAV_CMD_REQUEST_MESSAGE and cmd.param1 == mav.MAVLINK_MSG_ID_HEARTBEAT:
        return RequestStatus()
    return Refusal(mav.MAV_RESULT_UNSUPPORTED)


@dataclass(frozen=True)
class VehicleContext:
    """What a command's outcome depends on besides the commander."""

    payload_pos: np.ndarray  # (3,) m, the latest state's payload position
    t_s: float  # sim time of the latest state, s
    live_state: bool  # a simulator state was received and the flight has not diverged
    airborne: bool  # the simulator is running or paused (physics started)
    controller: str  # the active law
    home_m: np.ndarray | None = None  # (3,) m, the payload at the sim's initial pose (WAITING)
    # lockstep: sim time of the next control tick, s (None: real time, or no tick yet). A
    # mission started while armed begins there, at its first tick in MISSION: a flight's
    # ticks must not depend on when between two ticks the command came
    next_tick_s: float | None = None


@dataclass(frozen=True)
class Outcome:
    """COMMAND_ACK ``result`` and STATUSTEXT ``text`` of a request, and the node's changes:
    ``controller`` to switch to, ``motors_off_output`` to set (None: unchanged)."""

    result: int
    text: str = ""
    controller: str | None = None
    motors_off_output: bool | None = None
    reset: bool = False  # a fresh start: the node clears its failsafes and command schedule
    mode_text: str = ""  # the mode or arming changed: "HOLD (armed)"


def ack_result(verdict: Verdict) -> int:
    """MAV_RESULT of a commander verdict."""
    if verdict.accepted:
        return mav.MAV_RESULT_ACCEPTED
    return mav.MAV_RESULT_DENIED if verdict.denied else mav.MAV_RESULT_FAILED


def execute(
    request: Request | Refusal, commander: Commander, fence: FenceGuard, ctx: VehicleContext
) -> Outcome:
    """Carry out ``request`` on ``commander`` and the uploaded geofence ``fence`` (a stored
    mission that leaves it does not start). LoadCase is the shell's (it rebuilds the node)."""
    before = (commander.mode, commander.armed)
    outcome = _carry_out(request, commander, fence, ctx)
    if (commander.mode, commander.armed) == before:
        return outcome
    armed = "armed" if commander.armed else "disarmed"
    return replace(outcome, mode_text=f"{commander.mode.name} ({armed})")


def _carry_out(
    request: Request | Refusal, commander: Commander, fence: FenceGuard, ctx: VehicleContext
) -> Outcome:
    if isinstance(request, Refusal):
        return Outcome(request.result, request.text)
    if isinstance(request, RequestStatus):
        return Outcome(mav.MAV_RESULT_ACCEPTED)
    if isinstance(request, SetGeofence):
        error = fence.set_params(request.action, request.max_hor_dist_m, request.max_ver_dist_m)
        return Outcome(mav.MAV_RESULT_DENIED if error else mav.MAV_RESULT_ACCEPTED, error)
    if isinstance(request, StartMission) and commander.mission is not None:
        error = fence.mission_error(commander.mission)
        if error:
            return Outcome(mav.MAV_RESULT_DENIED, f"mission refused: {error}")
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
    elif isinstance(request, Land):
        verdict = commander.land(ctx.home_m, ctx.payload_pos, ctx.t_s)
    elif isinstance(request, Reset):
        verdict = commander.reset()
        return Outcome(ack_result(verdict), verdict.text, motors_off_output=False, reset=True)
    elif isinstance(request, StartMission):
        verdict = commander.start_mission(ctx.t_s if ctx.next_tick_s is None else ctx.next_tick_s)
    else:
        raise ValueError(f"{type(request).__name__} is carried out by the shell")
    return Outcome(ack_result(verdict), verdict.text, motors_off_output=motors_off)
