"""The telemetry the bridge streams and answers, built from its bus view (pure).

``build`` makes one message by id from a ``BusView`` and the vehicle's ``Status``; ``LinkStreams``
holds each link's schedule (SET/GET_MESSAGE_INTERVAL) and sends each simulator state once per
stream and link (a lockstep simulator idles slower than the streams)."""

from __future__ import annotations

from dataclasses import dataclass

from bridge import telemetry
from bridge.bus_view import BusView
from bridge.config import RatesConfig
from bridge.geo import HomeProjection
from bridge.px4 import Px4Mode
from bridge.telemetry import FormationPose
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays

MIN_INTERVAL_S = 0.02  # the fastest a client may set a stream (50 Hz)

STATE_MESSAGES = {
    mav.MAVLINK_MSG_ID_HEARTBEAT,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT,
    mav.MAVLINK_MSG_ID_VFR_HUD,
    mav.MAVLINK_MSG_ID_ALTITUDE,
    mav.MAVLINK_MSG_ID_ODOMETRY,
}
"""Messages that need a vehicle state (asked for without one: TEMPORARILY_REJECTED)."""


def default_rates_hz(rates: RatesConfig) -> dict[str, float]:
    """Each stream's rate from mavlink.toml [rates], Hz (0 off)."""
    return {
        "HEARTBEAT": rates.heartbeat_hz,
        "LOCAL_POSITION_NED": rates.local_position_hz,
        "ATTITUDE": rates.attitude_hz,
        "ATTITUDE_QUATERNION": rates.attitude_hz,
        "GLOBAL_POSITION_INT": rates.global_position_hz,
        "SYS_STATUS": rates.sys_status_hz,
        "EXTENDED_SYS_STATE": rates.sys_status_hz,
        "MISSION_CURRENT": rates.mission_current_hz,
        "HOME_POSITION": rates.home_position_hz,
        "GPS_GLOBAL_ORIGIN": rates.home_position_hz,
        "GPS_RAW_INT": rates.gps_raw_hz,
        "BATTERY_STATUS": rates.battery_hz,
        "VFR_HUD": rates.vfr_hud_hz,
        "ALTITUDE": rates.altitude_hz,
        "SYSTEM_TIME": rates.system_time_hz,
        "ODOMETRY": rates.odometry_hz,
        "ESTIMATOR_STATUS": rates.estimator_status_hz,
    }


def name_of(message_id: int) -> str:
    """The message's name ("" for an unknown id)."""
    cls = mav.mavlink_map.get(message_id)
    return cls.msgname if cls is not None else ""


@dataclass(frozen=True)
class Status:
    """What the streams need besides the bus view, at one instant."""

    now_s: float  # monotonic
    wall_s: float  # Unix time (SYSTEM_TIME)
    mode: Px4Mode  # the mode clients see
    armed: bool
    controller_heard: bool  # the fc's TANDEM_CONTROLLER_STATUS heard (it is ticking)
    errors_comm: int  # the links' bad bytes and dropped frames
    home: HomeProjection
    rotor_speed_max: float  # rad/s (VFR_HUD throttle)
    sw_version: tuple[int, int, int]
    sysid: int


POSED = {
    "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
    "GPS_RAW_INT", "VFR_HUD", "ALTITUDE", "ODOMETRY",
}  # fmt: skip
"""Messages of the pose clients see: sent only while it is fresh."""


def _posed(name: str, pose: FormationPose, state: SimStateArrays, view: BusView, st: Status):
    """A POSED message of ``pose`` (VFR_HUD's throttle from ``state``'s rotors)."""
    if name == "LOCAL_POSITION_NED":
        return telemetry.local_position_ned(pose)
    if name == "ATTITUDE":
        return telemetry.attitude(pose)
    if name == "ATTITUDE_QUATERNION":
        return telemetry.attitude_quaternion(pose)
    if name == "GLOBAL_POSITION_INT":
        return telemetry.global_position_int(pose, st.home, view.home_m)
    if name == "GPS_RAW_INT":
        return telemetry.gps_raw_int(pose, st.home)
    if name == "VFR_HUD":
        return telemetry.vfr_hud(pose, st.home, state.rotor_speed, st.rotor_speed_max)
    if name == "ALTITUDE":
        return telemetry.altitude(pose, st.home, view.home_m)
    return telemetry.odometry(pose, view.pose_std)


def build(view: BusView, message_id: int, st: Status):
    """The message ``message_id`` now, or None (unknown, or needs a fresh state); not
    MISSION_CURRENT, which the mission side builds."""
    name, now = name_of(message_id), st.now_s
    pose, state = view.pose, view.state
    if name == "HEARTBEAT":
        if not view.fc_alive(now):
            return None
        status = mav.MAV_STATE_EMERGENCY if view.diverged() else view.fc_heartbeat.system_status
        return telemetry.heartbeat(st.mode, st.armed, status)
    if name in POSED:
        if pose is None or state is None or not view.state_fresh(now):
            return None
        return _posed(name, pose, state, view, st)
    if name == "SYS_STATUS":
        return telemetry.sys_status(view.live(now), st.controller_heard, errors_comm=st.errors_comm)
    if name == "EXTENDED_SYS_STATE":
        return telemetry.extended_sys_state(st.armed)
    if name == "HOME_POSITION":
        return telemetry.home_position(st.home, view.home_m)
    if name == "GPS_GLOBAL_ORIGIN":
        return telemetry.gps_global_origin(st.home)
    if name == "ESTIMATOR_STATUS":
        if view.on_estimate and view.fc_estimator_status is not None and view.live(now):
            return view.fc_estimator_status  # the fc's EKF, as PX4's EKF2 reports itself
        t_us = pose.time_boot_ms * 1000 if pose is not None else 0
        return telemetry.estimator_status(t_us, view.live(now) and not view.on_estimate)
    if name == "BATTERY_STATUS":
        return telemetry.battery_status()
    if name == "SYSTEM_TIME":
        return telemetry.system_time(pose.time_boot_ms if pose is not None else 0, st.wall_s)
    if name == "FENCE_STATUS":
        return view.fc_fence_status
    if name == "AUTOPILOT_VERSION":
        return telemetry.autopilot_version(st.sw_version, st.sysid)
    return None


class LinkStreams:
    """Each link's stream schedule (as each PX4 MAVLink instance has its own rates) and which
    simulator state each stream last sent on it."""

    def __init__(self, rates_hz: dict[str, float], links: tuple[str, ...] = ("gcs", "api")):
        self.schedules = {name: telemetry.StreamSchedule(rates_hz) for name in links}
        self.default_intervals_s = dict(self.schedules[links[0]].intervals_s)
        self._state_sent: dict[tuple[str, str], int] = {}  # (link, stream) -> poses_rx sent

    def due(self, link: str, now_s: float) -> list[str]:
        return self.schedules[link].due(now_s)

    def repeats_state(self, link: str, name: str, poses_rx: int) -> bool:
        """Whether stream ``name`` would send pose update ``poses_rx`` again on ``link``
        (marks it sent otherwise)."""
        if name == "HEARTBEAT" or getattr(mav, f"MAVLINK_MSG_ID_{name}") not in STATE_MESSAGES:
            return False
        key = (link, name)
        if self._state_sent.get(key) == poses_rx:
            return True
        self._state_sent[key] = poses_rx
        return False

    def set_interval(self, link: str, message_id: int, interval_us: float) -> tuple[int, str]:
        """SET_MESSAGE_INTERVAL on ``link`` (0 the default, < 0 off): (MAV_RESULT, why)."""
        schedule, name = self.schedules[link], name_of(message_id)
        if name not in schedule.intervals_s:
            return mav.MAV_RESULT_UNSUPPORTED, ""
        if interval_us == 0:
            interval = self.default_intervals_s[name]
        elif interval_us < 0:
            interval = 0.0
        else:
            interval = max(interval_us * 1e-6, MIN_INTERVAL_S)
        if name == "HEARTBEAT" and interval <= 0:
            return mav.MAV_RESULT_DENIED, "HEARTBEAT cannot be turned off"
        schedule.set_interval(name, interval)
        return mav.MAV_RESULT_ACCEPTED, ""

    def interval_us(self, link: str, message_id: int) -> int:
        """GET_MESSAGE_INTERVAL's answer on ``link``: us, -1 off, 0 not a stream."""
        interval_s = self.schedules[link].intervals_s.get(name_of(message_id))
        if interval_s is None:
            return 0
        return round(interval_s * 1e6) if interval_s > 0 else -1
