"""Standard MAVLink telemetry of the vehicle from the bus state, in NED/FRD. No transport.

The vehicle a client sees is the payload: position and velocity are the payload's; the
attitude is the formation's (the normalized mean of the two quads' attitudes, sign-aligned,
with their mean body rates). Times ``time_boot_ms`` are the simulator's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bridge.geo import HomeProjection
from bridge.px4 import Px4Mode, base_mode
from messages.dialect import mavlink as mav
from messages.frames import flu_to_frd, quat_zup_to_ned, zup_to_ned
from messages.state import SimStateArrays, euler_zyx

# SYS_STATUS sensors the vehicle has (the simulator's truth stands in for them): MAVSDK's
# health needs gyro, accel, mag and GPS present+enabled+healthy, and PREARM_CHECK to arm;
# GEOFENCE is the simulator's box (MAVProxy reports a breach when it turns unhealthy).
SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_GEOFENCE
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)

# INT32 parameters travel bytewise, as PX4 sends them (bridge/params.py). PARAM_FLOAT is
# deprecated (2022-03), but PX4 still sets it beside PARAM_ENCODE_BYTEWISE, and so does this.
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
)


@dataclass(frozen=True)
class FormationPose:
    """Payload position/velocity NED (3,) m, m/s; formation attitude body FRD -> NED."""

    time_boot_ms: int
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    q_ned: np.ndarray  # (4,) w, x, y, z
    euler_ned: np.ndarray  # (3,) roll, pitch, yaw rad
    rates_frd: np.ndarray  # (3,) rad/s


def formation_pose(state: SimStateArrays) -> FormationPose:
    """The client's view of one TANDEM_SIM_STATE (the truth)."""
    return _pose(
        round(state.time_s * 1e6), state.payload_pos, state.payload_vel, state.quad_q,
        state.quad_rates,
    )  # fmt: skip


def estimate_pose(time_usec: int, x) -> FormationPose:
    """The client's view of one TANDEM_ESTIMATE (the fc's 26-state ``x``, docs/estimation.md:
    payload x, dx, y, dy, z, dz, then per quad alpha, dalpha, beta, dbeta, phi, dphi, theta,
    dtheta, psi, dpsi), as PX4 reports its estimator's output."""
    x = np.asarray(x, float)
    quads = x[6:].reshape(2, 10)
    euler, rates = quads[:, 4::2], quads[:, 5::2]  # (2, 3): phi, theta, psi and their rates
    return _pose(int(time_usec), x[0:6:2], x[1:6:2], _quat_zyx(euler), _body_rates(euler, rates))


def _quat_zyx(euler) -> np.ndarray:
    """Scalar-first quaternions (..., 4) of ZYX Euler angles (..., 3) (phi, theta, psi) rad."""
    h = 0.5 * np.asarray(euler, float)
    cr, sr = np.cos(h[..., 0]), np.sin(h[..., 0])
    cp, sp = np.cos(h[..., 1]), np.sin(h[..., 1])
    cy, sy = np.cos(h[..., 2]), np.sin(h[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def _body_rates(euler, euler_rates) -> np.ndarray:
    """Body rates (..., 3) rad/s of ZYX Euler angles (..., 3) and their rates (..., 3)."""
    phi, theta = euler[..., 0], euler[..., 1]
    dphi, dtheta, dpsi = euler_rates[..., 0], euler_rates[..., 1], euler_rates[..., 2]
    return np.stack(
        [
            dphi - np.sin(theta) * dpsi,
            np.cos(phi) * dtheta + np.sin(phi) * np.cos(theta) * dpsi,
            -np.sin(phi) * dtheta + np.cos(phi) * np.cos(theta) * dpsi,
        ],
        axis=-1,
    )


def _pose(time_usec: int, payload_pos, payload_vel, quad_q, quad_rates) -> FormationPose:
    """Payload position, velocity (3,) world z up; quad attitudes (2, 4) body FLU -> world
    scalar-first and body rates (2, 3) FLU -> the client's view."""
    q = np.asarray(quad_q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q2 = q[1] if float(np.dot(q[0], q[1])) >= 0 else -q[1]
    mean = q[0] + q2
    mean = mean / np.linalg.norm(mean)
    q_ned = quat_zup_to_ned(mean)
    return FormationPose(
        time_boot_ms=(time_usec // 1000) & 0xFFFFFFFF,
        position_ned=zup_to_ned(payload_pos),
        velocity_ned=zup_to_ned(payload_vel),
        q_ned=q_ned,
        euler_ned=euler_zyx(q_ned),
        rates_frd=flu_to_frd(np.mean(quad_rates, axis=0)),
    )


def local_position_ned(pose: FormationPose):
    p, v = pose.position_ned, pose.velocity_ned
    return mav.MAVLink_local_position_ned_message(pose.time_boot_ms, *map(float, p), *map(float, v))


def attitude(pose: FormationPose):
    e, w = pose.euler_ned, pose.rates_frd
    return mav.MAVLink_attitude_message(pose.time_boot_ms, *map(float, e), *map(float, w))


def attitude_quaternion(pose: FormationPose):
    return mav.MAVLink_attitude_quaternion_message(
        pose.time_boot_ms, *map(float, pose.q_ned), *map(float, pose.rates_frd)
    )


def global_position_int(pose: FormationPose, home: HomeProjection, home_m):
    """Lat/lon 1e7 deg, alt AMSL mm, relative_alt = height above home ``home_m`` (3,) world
    z up (the start pose) mm, velocity cm/s NED."""
    n, e, d = map(float, pose.position_ned)
    lat, lon = home.to_global(n, e)
    heading = math.degrees(float(pose.euler_ned[2])) % 360.0
    vn, ve, vd = (round(float(x) * 100) for x in pose.velocity_ned)
    return mav.MAVLink_global_position_int_message(
        pose.time_boot_ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round(home.altitude_amsl(d) * 1000),
        round((-d - float(home_m[2])) * 1000),
        _i16(vn),
        _i16(ve),
        _i16(vd),
        round(heading * 100) % 36000,
    )


def gps_raw_int(pose: FormationPose, home: HomeProjection):
    """GPS_RAW_INT: the simulator's truth where PX4 SITL has its simulated receiver (3D fix,
    exact): lat/lon 1e7 deg, alt AMSL mm, ground speed cm/s, course cdeg; dilution and
    satellites unknown (UINT16_MAX, 255), accuracies 0 mm (exact), no ellipsoid height (0)."""
    n, e, d = map(float, pose.position_ned)
    lat, lon = home.to_global(n, e)
    vn, ve = float(pose.velocity_ned[0]), float(pose.velocity_ned[1])
    speed = math.hypot(vn, ve)
    course = (
        round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000 if speed > 0.01 else 0xFFFF
    )
    return mav.MAVLink_gps_raw_int_message(
        pose.time_boot_ms * 1000, mav.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
        round(home.altitude_amsl(d) * 1000), 0xFFFF, 0xFFFF, min(round(speed * 100), 0xFFFE),
        course, 255, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def battery_status():
    """BATTERY_STATUS of a vehicle that measures no battery, in MAVLink's own "not measured"
    values: every cell UINT16_MAX, current / consumed / energy / remaining -1, temperature
    INT16_MAX, time remaining 0 (not provided), type and charge state unknown."""
    return mav.MAVLink_battery_status_message(
        0, mav.MAV_BATTERY_FUNCTION_UNKNOWN, mav.MAV_BATTERY_TYPE_UNKNOWN, 0x7FFF,
        [0xFFFF] * 10, -1, -1, -1, -1, 0, mav.MAV_BATTERY_CHARGE_STATE_UNDEFINED, [0] * 4, 0, 0,
    )  # fmt: skip


def vfr_hud(pose: FormationPose, home: HomeProjection, rotor_speed, rotor_speed_max: float):
    """VFR_HUD: ground speed m/s (airspeed the same: the simulator has no wind), heading deg,
    throttle % = mean rotor thrust share (omega^2 / omega_max^2), alt AMSL m, climb m/s up."""
    vn, ve, vd = map(float, pose.velocity_ned)
    speed = math.hypot(vn, ve)
    share = float(np.mean(np.square(np.asarray(rotor_speed, float)))) / rotor_speed_max**2
    heading = round(math.degrees(float(pose.euler_ned[2]))) % 360
    alt = home.altitude_amsl(float(pose.position_ned[2]))
    return mav.MAVLink_vfr_hud_message(
        speed, speed, heading, min(100, round(100 * share)), alt, -vd
    )


def altitude(pose: FormationPose, home: HomeProjection, home_m):
    """ALTITUDE m: monotonic = AMSL (no baro drift), local = up in the local frame, relative =
    height above home ``home_m`` (3,) world z up (the start pose); terrain and bottom clearance
    unknown (NaN: the vehicle has no terrain data)."""
    d = float(pose.position_ned[2])
    amsl = home.altitude_amsl(d)
    return mav.MAVLink_altitude_message(
        pose.time_boot_ms * 1000, amsl, amsl, -d, -d - float(home_m[2]), math.nan, math.nan
    )


def system_time(time_boot_ms: int, unix_s: float):
    """SYSTEM_TIME: the wall clock (us since 1970) and the vehicle's boot time (sim ms)."""
    return mav.MAVLink_system_time_message(round(unix_s * 1e6), time_boot_ms)


ESTIMATOR_FLAGS = (
    mav.ESTIMATOR_ATTITUDE
    | mav.ESTIMATOR_VELOCITY_HORIZ
    | mav.ESTIMATOR_VELOCITY_VERT
    | mav.ESTIMATOR_POS_HORIZ_REL
    | mav.ESTIMATOR_POS_HORIZ_ABS
    | mav.ESTIMATOR_POS_VERT_ABS
    | mav.ESTIMATOR_PRED_POS_HORIZ_REL
    | mav.ESTIMATOR_PRED_POS_HORIZ_ABS
)


def odometry(pose: FormationPose, std=None):
    """ODOMETRY as PX4 sends it: pose in LOCAL_NED, velocity and rates in BODY_FRD (the
    velocity rotated into the formation's body), an estimator of the autopilot, quality 100.
    Covariances: unknown (NaN first element) for the truth; from an estimate's standard
    deviations ``std`` (26,) (its order, SI) the diagonals only: position and velocity of the
    payload, the formation's attitude and rates as the mean of the two quads' Euler angles and
    their rates (independent errors; body rates taken as Euler rates near level)."""
    w, x, y, z = map(float, pose.q_ned)
    rot = np.array(  # body FRD -> NED
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    v_body = rot.T @ np.asarray(pose.velocity_ned, float)
    pose_cov = velocity_cov = [math.nan] + [0.0] * 20
    if std is not None:
        var = np.asarray(std, float) ** 2
        quads = var[6:].reshape(2, 10)
        angle_var = quads[:, 4::2].sum(axis=0) / 4.0  # var of the mean of two (phi, theta, psi)
        rate_var = quads[:, 5::2].sum(axis=0) / 4.0
        v_ned_var = np.diag(var[1:6:2])
        v_body_var = np.diag(rot.T @ v_ned_var @ rot)
        pose_cov = _upper_diagonal([*var[0:6:2], *angle_var])
        velocity_cov = _upper_diagonal([*v_body_var, *rate_var])
    return mav.MAVLink_odometry_message(
        pose.time_boot_ms * 1000, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD,
        *map(float, pose.position_ned), [w, x, y, z], *map(float, v_body),
        *map(float, pose.rates_frd), pose_cov, velocity_cov, 0,
        mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
    )  # fmt: skip


def _upper_diagonal(diagonal) -> list[float]:
    """The 21 entries of a 6x6 covariance's upper triangle (row-major) with ``diagonal`` (6,)."""
    out = [0.0] * 21
    index = 0
    for row in range(6):
        out[index] = float(diagonal[row])
        index += 6 - row
    return out


def estimator_status(time_usec: int, live: bool):
    """ESTIMATOR_STATUS: every solution PX4 reports as valid while the state is ``live`` (the
    simulator's truth stands in for the estimator: test ratios and accuracies 0), none else."""
    flags = ESTIMATOR_FLAGS if live else 0
    return mav.MAVLink_estimator_status_message(time_usec, flags, 0, 0, 0, 0, 0, 0, 0, 0)


def home_position(home: HomeProjection, home_m, time_usec: int = 0):
    """HOME_POSITION at ``home_m`` (3,) world z up, the start pose (the payload of the parked
    state), in global and local NED coordinates, attitude level."""
    n, e, d = map(float, zup_to_ned(home_m))
    lat, lon = home.to_global(n, e)
    return mav.MAVLink_home_position_message(
        round(lat * 1e7),
        round(lon * 1e7),
        round(home.altitude_amsl(d) * 1000),
        n,
        e,
        d,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        time_usec,
    )


def gps_global_origin(home: HomeProjection, time_usec: int = 0):
    return mav.MAVLink_gps_global_origin_message(
        round(home.lat0_deg * 1e7), round(home.lon0_deg * 1e7), round(home.alt0_m * 1000), time_usec
    )


def sys_status(
    live: bool, controller_heard: bool = True, drop_rate_comm: int = 0, errors_comm: int = 0
):
    """SYS_STATUS: every sensor present and enabled; healthy only while the state is ``live``
    (fresh and not diverged), PREARM_CHECK only once the fc's controller has reported too (as
    PX4's pre-arm check fails until its controllers run). Battery: none (-1)."""
    health = SENSORS if live else 0
    if not controller_heard:
        health &= ~mav.MAV_SYS_STATUS_PREARM_CHECK
    return mav.MAVLink_sys_status_message(
        SENSORS,
        SENSORS,
        health,
        0,
        0xFFFF,
        -1,
        -1,
        min(drop_rate_comm, 10000),
        min(errors_comm, 65535),
        0,
        0,
        0,
        0,
    )


def extended_sys_state(airborne: bool):
    landed = mav.MAV_LANDED_STATE_IN_AIR if airborne else mav.MAV_LANDED_STATE_ON_GROUND
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)


def autopilot_version(sw_version: tuple[int, int, int], uid: int):
    """AUTOPILOT_VERSION: capabilities MAVLINK2, MISSION_INT/FLOAT/FENCE, COMMAND_INT,
    SET_POSITION_TARGET_LOCAL_NED, PARAM_FLOAT, PARAM_ENCODE_BYTEWISE (``CAPABILITIES``);
    version as PX4 packs it."""
    major, minor, patch = sw_version
    packed = (major << 24) | (minor << 16) | (patch << 8) | mav.FIRMWARE_VERSION_TYPE_DEV
    return mav.MAVLink_autopilot_version_message(
        CAPABILITIES, packed, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
    )


def heartbeat(mode: Px4Mode, armed: bool, system_status: int):
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_PX4,
        base_mode(mode, armed),
        mode.custom_mode,
        system_status,
        3,
    )


def _i16(value: int) -> int:
    return max(-32768, min(32767, value))


class StreamSchedule:
    """Which streams are due: ``intervals_s`` maps a stream name to its period (0 = off).

    ``due(now_s)`` returns the names whose period elapsed (each at most once per call,
    re-anchored so a stall does not cause a burst)."""

    def __init__(self, rates_hz: dict[str, float]):
        self.intervals_s = {k: (1.0 / r if r > 0 else 0.0) for k, r in rates_hz.items()}
        self._next: dict[str, float] = {}

    def set_interval(self, name: str, interval_s: float) -> None:
        self.intervals_s[name] = max(0.0, interval_s)
        self._next.pop(name, None)

    def due(self, now_s: float) -> list[str]:
        out = []
        for name, interval in self.intervals_s.items():
            if interval <= 0:
                continue
            nxt = self._next.get(name, now_s)
            if now_s >= nxt:
                out.append(name)
                nxt += interval
                self._next[name] = nxt if nxt > now_s else now_s + interval
        return out
