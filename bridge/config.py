"""Bridge configuration: ``config/mavlink.toml`` into :class:`MavlinkConfig`, plus the few values
the bridge reads from the other config files (the geofence box from ``sim.toml`` and its margin
from ``reach.toml``: :mod:`common.geofence`; control period from ``timing.toml``, vehicle from
``vehicle.toml``), so no value is written twice.
"""

from __future__ import annotations

import dataclasses
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from common.bounds import StateBounds, load_bounds
from common.config import ConfigError, default_config_dir, load_config, param
from common.geofence import Fence, FenceParams, GeofenceBox, load_box, load_fence_params
from common.reach import load_reach
from common.timing import load_timing
from common.vehicle import VehicleParams, load_vehicle


def _check_remote(remote: str) -> None:
    if remote == "":
        return
    host, _, port = remote.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"remote {remote!r} must be HOST:PORT or empty")


def parse_allow(entry: str) -> tuple[str, int | None]:
    """An allowlist entry "HOST" or "HOST:PORT" (HOST an IP address) as (host, port or None)."""
    host, sep, port = entry.rpartition(":")
    if not sep:
        host, port = entry, ""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"allow entry {entry!r}: HOST must be an IP address") from None
    if port and not (port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"allow entry {entry!r}: PORT must be 1..65535")
    return host, int(port) if port else None


@dataclass(frozen=True)
class LinkConfig:
    """One UDP link: binds ``port``, sends to ``remote`` and to every peer that sends to it."""

    port: int = param(ge=0, le=65535, doc="UDP port bound (0 = any free port)")
    remote: str = param(doc="HOST:PORT telemetry is also sent to ('' = none)")
    signing: Literal["auto", "on", "off"] = param(
        "auto", doc="MAVLink 2 signing: auto = on unless bind_host is a loopback address"
    )
    allow: tuple[str, ...] = param((), doc='senders accepted, "HOST" or "HOST:PORT" (empty: any)')

    def __post_init__(self) -> None:
        if (
            isinstance(self.port, bool)
            or not isinstance(self.port, int)
            or not 0 <= self.port <= 65535
        ):
            raise ValueError(f"port {self.port!r} must be 0..65535")
        _check_remote(self.remote)
        for entry in self.allow:
            parse_allow(entry)

    @property
    def remote_address(self) -> tuple[str, int] | None:
        """(host, port) of ``remote`` or None."""
        if not self.remote:
            return None
        host, _, port = self.remote.rpartition(":")
        return host, int(port)


@dataclass(frozen=True)
class HomeConfig:
    """WGS84 position of the local origin (payload (0, 0, 0) world)."""

    latitude_deg: float = param(units="deg", ge=-90, le=90, doc="latitude")
    longitude_deg: float = param(units="deg", ge=-180, le=180, doc="longitude")
    altitude_amsl_m: float = param(units="m", doc="altitude above mean sea level")


@dataclass(frozen=True)
class RatesConfig:
    """Default stream rates, Hz (0 = off until a client asks with SET_MESSAGE_INTERVAL)."""

    heartbeat_hz: float = param(units="Hz", gt=0, le=50, doc="HEARTBEAT")
    local_position_hz: float = param(units="Hz", ge=0, le=50, doc="LOCAL_POSITION_NED")
    attitude_hz: float = param(units="Hz", ge=0, le=50, doc="ATTITUDE, ATTITUDE_QUATERNION")
    global_position_hz: float = param(units="Hz", ge=0, le=50, doc="GLOBAL_POSITION_INT")
    sys_status_hz: float = param(units="Hz", ge=0, le=50, doc="SYS_STATUS, EXTENDED_SYS_STATE")
    mission_current_hz: float = param(
        units="Hz", ge=0, le=50, doc="MISSION_CURRENT (also sent at once on every change)"
    )
    home_position_hz: float = param(units="Hz", ge=0, le=50, doc="HOME_POSITION, GPS_GLOBAL_ORIGIN")
    gps_raw_hz: float = param(units="Hz", ge=0, le=50, doc="GPS_RAW_INT")
    battery_hz: float = param(units="Hz", ge=0, le=50, doc="BATTERY_STATUS")
    vfr_hud_hz: float = param(units="Hz", ge=0, le=50, doc="VFR_HUD")
    altitude_hz: float = param(units="Hz", ge=0, le=50, doc="ALTITUDE")
    system_time_hz: float = param(units="Hz", ge=0, le=50, doc="SYSTEM_TIME")
    odometry_hz: float = param(units="Hz", ge=0, le=50, doc="ODOMETRY")
    estimator_status_hz: float = param(units="Hz", ge=0, le=50, doc="ESTIMATOR_STATUS")


@dataclass(frozen=True)
class MissionConfig:
    """How NAV_WAYPOINT items become timed payload waypoints."""

    speed_m_s: float = param(units="m/s", gt=0, doc="mean speed of a leg")
    max_speed_m_s: float = param(units="m/s", gt=0, doc="highest speed an item or parameter sets")
    max_accel_m_s2: float = param(units="m/s^2", gt=0, doc="peak acceleration of a leg")
    min_leg_s: float = param(units="s", gt=0, doc="shortest leg")
    acceptance_radius_m: float = param(units="m", gt=0, doc="default acceptance radius")
    max_items: int = param(ge=1, le=65535, doc="largest mission accepted")

    MOVED_KEYS: ClassVar[dict[str, str]] = {
        "geofence_margin_m": "reach.toml (geofence_margin_m: one margin for ground, fc and bridge)"
    }

    def __post_init__(self) -> None:
        if self.speed_m_s > self.max_speed_m_s:
            raise ValueError("speed_m_s must not exceed max_speed_m_s")


@dataclass(frozen=True)
class TimeoutsConfig:
    state_stale_s: float = param(units="s", gt=0, doc="no sim state: telemetry stale")
    fc_lost_s: float = param(units="s", gt=0, doc="no fc HEARTBEAT: vehicle gone")
    offboard_setpoint_s: float = param(units="s", gt=0, doc="no offboard setpoint: HOLD")
    command_ack_s: float = param(units="s", gt=0, doc="wait for the fc's answer")


@dataclass(frozen=True)
class AutoConfig:
    """AUTO.TAKEOFF and AUTO.RTL (PX4's parameters; PARAM_SET changes them)."""

    takeoff_alt_m: float = param(units="m", gt=0, doc="MIS_TAKEOFF_ALT: above home")
    rtl_return_alt_m: float = param(units="m", gt=0, doc="RTL_RETURN_ALT: above home")


@dataclass(frozen=True)
class DatalinkConfig:
    """What the vehicle does when the UDP ground stations fall silent (PX4's parameters)."""

    loss_action: int = param(
        ge=0, le=3, doc="NAV_DLL_ACT: 0 disabled, 1 hold, 2 return, 3 land (5, 6 unsupported)"
    )
    loss_timeout_s: float = param(units="s", gt=0, doc="COM_DL_LOSS_T: silence before the action")


@dataclass(frozen=True)
class LockstepConfig:
    """A lockstep stack while a UDP client is connected (PX4 SITL runs at the wall clock)."""

    client_pace: float = param(
        ge=0, le=100,
        doc="at most this x wall clock while a client is connected (1 or more; 0: timing.toml's pace)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        if 0 < self.client_pace < 1:
            raise ValueError("client_pace must be 0 (timing.toml's pace) or at least 1")


@dataclass(frozen=True)
class MavlinkConfig:
    """``config/mavlink.toml``."""

    bind_host: str = param(doc="address both UDP links bind")
    gcs_link: LinkConfig = param(doc="ground-station link (PX4 SITL: bind 18570, send 14550)")
    api_link: LinkConfig = param(doc="API link (PX4 SITL: bind 14580, send 14540)")
    home: HomeConfig = param(doc="local origin on the globe")
    rates: RatesConfig = param(doc="stream rates")
    mission: MissionConfig = param(doc="mission translation")
    timeouts: TimeoutsConfig = param(doc="timeouts")
    datalink: DatalinkConfig = param(doc="ground-station loss failsafe")
    auto: AutoConfig = param(doc="takeoff and return altitudes")
    lockstep: LockstepConfig = param(doc="pace of a lockstep stack for clients")


@dataclass(frozen=True)
class BridgeSettings:
    """Everything the bridge reads from the config directory."""

    mavlink: MavlinkConfig
    geofence: GeofenceBox  # the simulator's box
    fence: Fence  # where the payload may be sent: the box less reach.toml's margin
    fence_params: FenceParams  # geofence.toml: GF_ACTION, GF_MAX_*_DIST at the fc's start
    control_period_s: float
    state_stale_s: float  # no state this long: telemetry stale (mavlink.toml's, plus a paced gap)
    vehicle: VehicleParams
    bounds: StateBounds
    config_dir: Path
    lockstep: bool = False  # the simulator runs lockstep (not paced to the wall clock)
    sensors: str = "truth"  # timing.toml's: "simulated" = the fc flies on its estimate


def load_settings(config_dir: str | Path | None = None, **overrides) -> BridgeSettings:
    """Load ``mavlink.toml`` (+ geofence, control period, vehicle, bounds) from ``config_dir``.

    ``overrides``: ``bind_host``, ``gcs_port``, ``gcs_remote``, ``api_port``, ``api_remote``,
    ``signing`` (both links), and timing.toml's ``mode`` / ``speed`` (None = keep the file's value), e.g. from the
    command line. A lockstep simulator paced slower than real time holds each state longer than
    a period: the staleness timeout grows by that much.
    """
    directory = Path(config_dir) if config_dir is not None else default_config_dir()
    cfg = load_config(directory / "mavlink.toml", MavlinkConfig)
    try:
        gcs = dataclasses.replace(
            cfg.gcs_link,
            **_pick(overrides, port="gcs_port", remote="gcs_remote", signing="signing"),
        )
        api = dataclasses.replace(
            cfg.api_link,
            **_pick(overrides, port="api_port", remote="api_remote", signing="signing"),
        )
    except ValueError as exc:
        raise ConfigError(f"command line: {exc}") from None
    host = overrides.get("bind_host")
    cfg = dataclasses.replace(
        cfg, gcs_link=gcs, api_link=api, bind_host=cfg.bind_host if host is None else host
    )
    timing = load_timing(directory).overridden(overrides.get("mode"), overrides.get("speed"))
    paced_s = 0.0
    if timing.mode == "lockstep":
        paced_s = timing.lockstep_state_gap_s() - timing.control_period_s
    return BridgeSettings(
        mavlink=cfg,
        geofence=load_box(directory),
        fence=load_reach(directory)[1],
        fence_params=load_fence_params(directory),
        control_period_s=timing.control_period_s,
        state_stale_s=cfg.timeouts.state_stale_s + paced_s,
        vehicle=load_vehicle(directory),
        bounds=load_bounds(directory),
        config_dir=directory,
        lockstep=timing.mode == "lockstep",
        sensors=timing.sensors,
    )


def _pick(overrides: dict, **names: str) -> dict:
    return {field: overrides[k] for field, k in names.items() if overrides.get(k) is not None}
