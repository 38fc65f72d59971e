"""The vehicle's settable values and the PARAM table over them (pure: no bus, no sockets).

``Tunables`` holds what a client may change (PARAM_SET, DO_CHANGE_SPEED) and what the fc
confirmed (its control law, its geofence parameters); ``vehicle_params`` serves them, with the
read-only settings, as PX4-named parameters (bridge/params.py)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from bridge import datalink
from bridge.config import BridgeSettings
from bridge.mission_plan import PlanLimits
from bridge.params import INT32, REAL32, Param, ParamTable
from common.geofence import UploadedFence
from messages.dialect import CONTROLLER_IDS
from messages.dialect import mavlink as mav

RADIUS_MAX_M = 5.0  # NAV_ACC_RAD's upper bound
DLL_TIMEOUT_MAX_S = 300.0  # COM_DL_LOSS_T's upper bound
GF_DIST_MAX_M = 10000.0  # GF_MAX_HOR_DIST / GF_MAX_VER_DIST upper bound


@dataclass
class Tunables:
    """The vehicle's values a client sets or the fc confirms (SI units, world z up)."""

    speed_m_s: float  # TDM_WP_SPEED: mean leg speed of translated missions
    takeoff_alt_m: float  # MIS_TAKEOFF_ALT, above home
    rtl_alt_m: float  # RTL_RETURN_ALT, above home
    dll_action: int  # NAV_DLL_ACT (bridge/datalink.py)
    dll_timeout_s: float  # COM_DL_LOSS_T
    limits: PlanLimits  # mission bounds; NAV_ACC_RAD is its acceptance radius
    gf_action: int  # GF_ACTION, the fc's
    fence: UploadedFence  # the geofence the fc accepted, with GF_MAX_HOR/VER_DIST
    controller: int | None = None  # TANDEM_CONTROLLER of the fc (None: not heard yet)

    @classmethod
    def of(cls, settings: BridgeSettings) -> Tunables:
        """The start values: mavlink.toml's, the fc's geofence.toml and reach.toml's fence."""
        cfg, gf = settings.mavlink, settings.fence_params
        limits = PlanLimits(
            fence=settings.fence,
            payload_x_min_m=settings.bounds.payload_x_min_m,
            max_speed_m_s=cfg.mission.max_speed_m_s,
            max_accel_m_s2=cfg.mission.max_accel_m_s2,
            min_leg_s=cfg.mission.min_leg_s,
            acceptance_radius_m=cfg.mission.acceptance_radius_m,
        )
        return cls(
            speed_m_s=cfg.mission.speed_m_s,
            takeoff_alt_m=cfg.auto.takeoff_alt_m,
            rtl_alt_m=cfg.auto.rtl_return_alt_m,
            dll_action=cfg.datalink.loss_action,
            dll_timeout_s=cfg.datalink.loss_timeout_s,
            limits=limits,
            gf_action=gf.action,
            fence=UploadedFence(max_hor_dist_m=gf.max_hor_dist_m, max_ver_dist_m=gf.max_ver_dist_m),
        )

    def fc_accepted(self, command: int, params: tuple) -> None:
        """The fc accepted a parameter's ``(command, params7)`` (vehicle_params' fc commands)."""
        if command == mav.MAV_CMD_TANDEM_SET_CONTROLLER:
            self.controller = round(params[0])
        elif command == mav.MAV_CMD_TANDEM_SET_GEOFENCE:
            self.gf_action = round(params[0])
            self.fence = dataclasses.replace(
                self.fence, max_hor_dist_m=params[1], max_ver_dist_m=params[2]
            )

    def geofence_command(self, action=None, hor_m=None, ver_m=None) -> tuple:
        """MAV_CMD_TANDEM_SET_GEOFENCE with one of GF_ACTION / GF_MAX_HOR/VER_DIST changed."""
        f = self.fence
        values = (
            float(self.gf_action if action is None else round(action)),
            f.max_hor_dist_m if hor_m is None else hor_m,
            f.max_ver_dist_m if ver_m is None else ver_m,
        )
        return (mav.MAV_CMD_TANDEM_SET_GEOFENCE, (*values, 0, 0, 0, 0))


def _in(low: float, high: float, text: str):
    """A check: None for ``low < v <= high``, else ``text``."""
    return lambda v: None if low < v <= high else text


def vehicle_params(settings: BridgeSettings, tune: Tunables, sysid: int) -> ParamTable:
    """The PARAM table: getters read ``tune`` (and ``settings``), setters change it here or
    return the fc command that changes it there."""
    s, cfg = settings, settings.mavlink
    names = {v: k for k, v in CONTROLLER_IDS.items()}
    top_speed, top_alt = cfg.mission.max_speed_m_s, tune.limits.fence.max_m[2]

    def law() -> float:
        return -1.0 if tune.controller is None else float(tune.controller)

    def check_law(v: float) -> str | None:
        return None if round(v) in names else f"must be one of {sorted(names)} ({names})"

    def set_law(v: float) -> tuple:
        return (mav.MAV_CMD_TANDEM_SET_CONTROLLER, (float(round(v)), 0, 0, 0, 0, 0, 0))

    def setter(field: str, convert=float):
        return lambda v: setattr(tune, field, convert(v))

    def set_radius(v: float) -> None:
        tune.limits = dataclasses.replace(tune.limits, acceptance_radius_m=v)

    def check_dll(v: float) -> str | None:
        return None if round(v) in datalink.ACTIONS else (
            "must be 0 disabled, 1 hold, 2 return or 3 land (5, 6 unsupported)"
        )  # fmt: skip

    def check_gf_action(v: float) -> str | None:
        return None if round(v) in range(6) else (
            "must be 0 none, 1 warning, 2 hold, 3 return, 4 terminate or 5 land"
        )  # fmt: skip

    def check_gf_dist(v: float) -> str | None:
        return None if 0 <= v <= GF_DIST_MAX_M else "must be in [0, 10000] m (0: off)"

    check_speed = _in(0, top_speed, f"must be in (0, {top_speed}] m/s")
    check_radius = _in(0, RADIUS_MAX_M, "must be in (0, 5] m")
    check_alt = _in(0, top_alt, f"must be in (0, {top_alt:.1f}] m (the geofence)")
    check_dll_t = _in(0, DLL_TIMEOUT_MAX_S, "must be in (0, 300] s")
    return ParamTable(
        [
            Param("TDM_CTRL_LAW", INT32, "control law of the running fc: 0 MPC, 1 LQR", law, check_law, set_law),
            Param("TDM_WP_SPEED", REAL32, "m/s, mean leg speed of translated missions", lambda: tune.speed_m_s, check_speed, setter("speed_m_s")),
            Param("TDM_CTRL_PERIOD", REAL32, "s, control period (timing.toml)", lambda: s.control_period_s),
            Param("TDM_CABLE_LEN", REAL32, "m, cable length (vehicle.toml)", lambda: s.vehicle.cable_length),
            Param("TDM_PAYLOAD_M", REAL32, "kg, payload mass (vehicle.toml)", lambda: s.vehicle.payload_mass),
            Param("TDM_QUAD_M", REAL32, "kg, mass of each quad (vehicle.toml)", lambda: s.vehicle.quad_mass),
            Param("TDM_ROTOR_MAX", REAL32, "rad/s, highest rotor speed (vehicle.toml)", lambda: s.vehicle.rotor_speed_max),
            Param("TDM_X_MIN", REAL32, "m, payload x bound (bounds.toml)", lambda: s.bounds.payload_x_min_m),
            Param("NAV_ACC_RAD", REAL32, "m, default acceptance radius", lambda: tune.limits.acceptance_radius_m, check_radius, set_radius),
            Param("COM_OF_LOSS_T", REAL32, "s, offboard setpoint loss timeout", lambda: cfg.timeouts.offboard_setpoint_s),
            Param("MIS_TAKEOFF_ALT", REAL32, "m above home, takeoff altitude", lambda: tune.takeoff_alt_m, check_alt, setter("takeoff_alt_m")),
            Param("RTL_RETURN_ALT", REAL32, "m above home, lowest return altitude", lambda: tune.rtl_alt_m, check_alt, setter("rtl_alt_m")),
            Param("NAV_DLL_ACT", INT32, "UDP GCS loss action: 0 none, 1 hold, 2 return, 3 land", lambda: float(tune.dll_action), check_dll, setter("dll_action", round)),
            Param("COM_DL_LOSS_T", REAL32, "s, UDP GCS silence before NAV_DLL_ACT", lambda: tune.dll_timeout_s, check_dll_t, setter("dll_timeout_s")),
            Param("GF_ACTION", INT32, "geofence breach action: 0 none 1 warn 2 hold 3 return 4 terminate 5 land", lambda: float(tune.gf_action), check_gf_action, lambda v: tune.geofence_command(action=v)),
            Param("GF_MAX_HOR_DIST", REAL32, "m, max horizontal distance from home (0: off)", lambda: tune.fence.max_hor_dist_m, check_gf_dist, lambda v: tune.geofence_command(hor_m=v)),
            Param("GF_MAX_VER_DIST", REAL32, "m, max vertical distance above home (0: off)", lambda: tune.fence.max_ver_dist_m, check_gf_dist, lambda v: tune.geofence_command(ver_m=v)),
            Param("MAV_SYS_ID", INT32, "system id of the vehicle", lambda: float(sysid)),
        ]
    )  # fmt: skip
