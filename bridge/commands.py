"""Client COMMAND_LONG / COMMAND_INT -> what the bridge does about it. No transport.

:func:`translate` returns one action; the shell carries it out and answers the client with one
COMMAND_ACK (for :class:`ToFc`, the fc's own result). Parameters a command does not use may be
NaN or inf (MAVSDK fills them with NaN): they are set to 0 before anything is re-originated.
Unknown commands get MAV_RESULT_UNSUPPORTED, never silence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge import px4
from bridge.geo import HomeProjection
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup
from messages.vocabulary import Mode


@dataclass(frozen=True)
class Reply:
    """Answer the client at once."""

    result: int
    text: str = ""


@dataclass(frozen=True)
class ToFc:
    """Send COMMAND_LONG ``command`` with ``params`` (7 finite floats) to the fc; relay its ACK."""

    command: int
    params: tuple


@dataclass(frozen=True)
class StartMission:
    """Upload the client's mission from item ``first_seq`` (from where the payload is) and start it."""

    first_seq: int


@dataclass(frozen=True)
class SetCurrent:
    """Make client item ``seq`` the current one (a running mission flies there next)."""

    seq: int


@dataclass(frozen=True)
class Goto:
    """Fly the payload to ``target_m`` (3,) world z up (DO_REPOSITION)."""

    target_m: np.ndarray


@dataclass(frozen=True)
class StartOffboard:
    """Enter OFFBOARD: follow the streamed SET_POSITION_TARGET_LOCAL_NED."""


@dataclass(frozen=True)
class SendMessage:
    """Send message ``message_id`` once to the client (REQUEST_MESSAGE), ACK ACCEPTED."""

    message_id: int


@dataclass(frozen=True)
class SetInterval:
    """Stream ``message_id`` every ``interval_us`` (-1 off, 0 default)."""

    message_id: int
    interval_us: float


@dataclass(frozen=True)
class Takeoff:
    """AUTO.TAKEOFF to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT)."""

    altitude_m: float | None


@dataclass(frozen=True)
class ReturnToLaunch:
    """AUTO.RTL: climb to RTL_RETURN_ALT, over home, land (bridge/auto_modes.py)."""


@dataclass(frozen=True)
class GetInterval:
    """Answer MESSAGE_INTERVAL of ``message_id`` on the asking link (GET_MESSAGE_INTERVAL)."""

    message_id: int


@dataclass(frozen=True)
class ChangeSpeed:
    """Fly missions at ``speed_m_s`` (None: keep the speed, re-plan nothing else)."""

    speed_m_s: float | None


@dataclass(frozen=True)
class CommandRequest:
    """A client's command, COMMAND_LONG or COMMAND_INT (``frame``, ``x``/``y`` ints)."""

    command: int
    params: tuple  # 7 floats as received (COMMAND_INT: param5/6 are x/y * 1e-7 degrees)
    frame: int | None = None  # COMMAND_INT's frame; None for COMMAND_LONG


def request_of(msg) -> CommandRequest:
    """CommandRequest of a COMMAND_LONG or COMMAND_INT message."""
    if msg.get_type() == "COMMAND_INT":
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        return CommandRequest(msg.command, params, msg.frame)
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return CommandRequest(msg.command, params)


def finite(params) -> tuple:
    """``params`` with every NaN / inf set to 0 (unused parameters)."""
    return tuple(float(p) if math.isfinite(p) else 0.0 for p in params)


@dataclass(frozen=True)
class VehicleView:
    """What the translation needs to know about the vehicle now."""

    armed: bool
    has_mission: bool
    resume_seq: int  # item a paused or interrupted mission continues from
    payload_m: np.ndarray  # (3,) world z up
    home_m: np.ndarray  # (3,) world z up: the start pose (bridge/bus_view.py)
    setpoint_fresh: bool  # an offboard setpoint arrived within the timeout


def translate(req: CommandRequest, view: VehicleView, home: HomeProjection):
    """The action for one client command."""
    cmd, p = req.command, req.params
    if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
        return ToFc(cmd, finite(p))
    if cmd == mav.MAV_CMD_DO_SET_MODE:
        return _set_mode(p, view)
    if cmd == mav.MAV_CMD_MISSION_START:
        if not view.has_mission:
            return Reply(mav.MAV_RESULT_DENIED, "no mission uploaded")
        first = p[0] if math.isfinite(p[0]) else 0.0
        return StartMission(max(0, round(first)))
    if cmd == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
        if not (view.has_mission and math.isfinite(p[0]) and p[0] >= 0):
            return Reply(mav.MAV_RESULT_DENIED, "no such mission item")
        return SetCurrent(round(p[0]))
    if cmd == mav.MAV_CMD_NAV_LAND:
        return ToFc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7)  # tandem's land: back to the start, disarm
    if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return _armed(view, ReturnToLaunch())
    if cmd == mav.MAV_CMD_NAV_TAKEOFF:
        return _takeoff(req, view, home)
    if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
        return ToFc(mav.MAV_CMD_DO_SET_MODE, _tandem_mode(Mode.HOLD))
    if cmd == mav.MAV_CMD_DO_PAUSE_CONTINUE:
        if math.isfinite(p[0]) and round(p[0]) == 1:
            if not view.has_mission:
                return Reply(mav.MAV_RESULT_DENIED, "no mission to continue")
            return StartMission(view.resume_seq)
        return ToFc(mav.MAV_CMD_DO_SET_MODE, _tandem_mode(Mode.HOLD))
    if cmd == mav.MAV_CMD_DO_REPOSITION:
        return _reposition(req, view, home)
    if cmd == mav.MAV_CMD_GET_HOME_POSITION:
        return SendMessage(mav.MAVLINK_MSG_ID_HOME_POSITION)
    if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
        if not math.isfinite(p[0]):
            return Reply(mav.MAV_RESULT_DENIED, "REQUEST_MESSAGE without a message id")
        return SendMessage(round(p[0]))
    if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return SendMessage(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return Reply(mav.MAV_RESULT_DENIED, "SET_MESSAGE_INTERVAL needs an id and interval")
        return SetInterval(round(p[0]), p[1])
    if cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
        if not math.isfinite(p[0]):
            return Reply(mav.MAV_RESULT_DENIED, "GET_MESSAGE_INTERVAL needs a message id")
        return GetInterval(round(p[0]))
    if cmd == mav.MAV_CMD_DO_CHANGE_SPEED:
        return _change_speed(p)
    if cmd == mav.MAV_CMD_DO_SET_HOME:
        return Reply(mav.MAV_RESULT_DENIED, "home is fixed: the start pose the fc lands at")
    if cmd == mav.MAV_CMD_TANDEM_SET_CONTROLLER:
        return ToFc(cmd, finite(p))
    return Reply(mav.MAV_RESULT_UNSUPPORTED)


def _armed(view: VehicleView, action):
    return action if view.armed else Reply(mav.MAV_RESULT_DENIED, "arm first")


def _takeoff(req: CommandRequest, view: VehicleView, home: HomeProjection):
    """NAV_TAKEOFF: param7 altitude (COMMAND_LONG and GLOBAL frames: AMSL; a relative
    COMMAND_INT frame: above home; NaN: MIS_TAKEOFF_ALT). Straight up: lat/lon are ignored."""
    alt = req.params[6]
    if not math.isfinite(alt):
        return _armed(view, Takeoff(None))
    relative = req.frame in (
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    )
    above_home = float(alt) if relative else float(alt) - home.alt0_m - float(view.home_m[2])
    return _armed(view, Takeoff(above_home))


def _change_speed(p):
    """DO_CHANGE_SPEED: param1 speed type (airspeed 0 and ground speed 1 are the same here:
    no wind), param2 m/s (-1 or -2: no change)."""
    kind, speed = p[0], p[1]
    if math.isfinite(kind) and round(kind) not in (0, 1):
        return Reply(mav.MAV_RESULT_DENIED, "DO_CHANGE_SPEED: only air or ground speed (0, 1)")
    if not math.isfinite(speed):
        return Reply(mav.MAV_RESULT_DENIED, "DO_CHANGE_SPEED needs a speed")
    return ChangeSpeed(None if speed < 0 else float(speed))


def _tandem_mode(mode: int) -> tuple:
    return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode), 0.0, 0.0, 0.0, 0.0, 0.0)


def _set_mode(p, view: VehicleView):
    wanted = px4.requested_mode(*finite(p[:3]))
    if wanted is None:
        return Reply(mav.MAV_RESULT_DENIED, "DO_SET_MODE needs PX4 custom modes")
    if wanted == px4.LOITER:
        return ToFc(mav.MAV_CMD_DO_SET_MODE, _tandem_mode(Mode.HOLD))
    if wanted == px4.MISSION:
        if not view.has_mission:
            return Reply(mav.MAV_RESULT_DENIED, "no mission uploaded")
        return StartMission(view.resume_seq)
    if wanted == px4.LAND:
        return ToFc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7)
    if wanted == px4.RTL:
        return _armed(view, ReturnToLaunch())
    if wanted == px4.TAKEOFF:
        return _armed(view, Takeoff(None))
    if wanted == px4.OFFBOARD:
        if not view.setpoint_fresh:
            return Reply(
                mav.MAV_RESULT_TEMPORARILY_REJECTED, "OFFBOARD needs a setpoint stream first"
            )
        if not view.armed:
            return Reply(mav.MAV_RESULT_DENIED, "OFFBOARD needs an armed vehicle: arm first")
        return StartOffboard()
    return Reply(
        mav.MAV_RESULT_DENIED,
        f"mode {wanted.name} unavailable (AUTO.LOITER, .MISSION, .TAKEOFF, .RTL, .LAND, OFFBOARD)",
    )


def _reposition(req: CommandRequest, view: VehicleView, home: HomeProjection):
    """DO_REPOSITION: param5/6 lat/lon deg (NaN = here), param7 alt (NaN = here), frame of a
    COMMAND_INT (GLOBAL_INT: AMSL, GLOBAL_RELATIVE_ALT_INT: above home); COMMAND_LONG: AMSL."""
    if not view.armed:
        return Reply(mav.MAV_RESULT_DENIED, "reposition needs an armed vehicle: arm first")
    _, _, _, _, lat, lon, alt = req.params
    if req.frame is not None and req.frame not in (
        mav.MAV_FRAME_GLOBAL,
        mav.MAV_FRAME_GLOBAL_INT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ):
        return Reply(mav.MAV_RESULT_UNSUPPORTED, "reposition frame must be global")
    here = np.asarray(view.payload_m, float)
    relative = req.frame in (
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    )
    # COMMAND_INT carries int 0 for "not set" where COMMAND_LONG carries NaN
    lat_set = math.isfinite(lat) and not (req.frame is not None and lat == 0 and lon == 0)
    if lat_set and math.isfinite(lon):
        north, east = home.to_local(lat, lon)
        target = ned_to_zup([north, east, 0.0])
        target[2] = here[2]
    else:
        target = here.copy()
    if math.isfinite(alt):
        target[2] = float(view.home_m[2]) + alt if relative else alt - home.alt0_m
    return Goto(target)
