"""Simulator configuration: ``config/sim.toml`` loaded into frozen dataclasses.

Tables: ``plant`` (multiplicative factors on vehicle.toml's parameters: the vehicle this
simulator integrates, which the flight controller never reads), ``physics`` (integration
rate, motor lag, cable drift stabilization),
``initial`` (payload position and cable angles of the trim pose), ``divergence``
(limits that end a run), ``disturbances`` (wind, gusts, published-state noise; all
off by default), ``node`` (the process shell's clock and rates) and ``sensors`` (the IMU
and motion-capture models flown on when timing.toml says ``sensors = "simulated"``). Errors name the
file and the dotted field (see :mod:`common.config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from common.config import ConfigError, load_file, param

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlantParameters:
    """The physical constants the simulator integrates (vehicle.toml times [plant]); SI."""

    quad_mass: tuple[float, float]  # kg, quad 1, quad 2
    payload_mass: float  # kg
    inertia: Vec3  # kg m^2, (I_xx, I_yy, I_zz) of each quad (body axes)
    gravity: float  # m/s^2, along -z
    arm_length: float  # m, hub to rotor centre
    cable_length: float  # m, both cables
    thrust_coefficient: float  # N/(rad/s)^2, k_F
    horizontal_coefficient: float  # N/(rad/s)^2, k_M
    rotor_speed_min: float  # rad/s
    rotor_speed_max: float  # rad/s


@dataclass(frozen=True)
class PlantConfig:
    """Multiplicative factors on vehicle.toml's parameters for the simulated vehicle (1 = nominal).

    Only the simulator applies them; a robustness figure is "controller model (vehicle.toml)
    flying plant (vehicle.toml x these factors)".
    """

    # A factor outside 0.1..10 is no longer the same vehicle (a
    # typo such as 1e9 would start a stack that diverges at once): refused at start.
    payload_mass: float = param(1.0, ge=0.1, le=10.0, doc="factor on payload_mass, 0.1..10")
    quad_mass: tuple[float, float] = param(
        (1.0, 1.0), ge=0.1, le=10.0, doc="factors on quad_mass: [q1, q2], 0.1..10"
    )
    quad_inertia: Vec3 = param(
        (1.0, 1.0, 1.0),
        ge=0.1,
        le=10.0,
        doc="factors on inertia_xx, inertia_yy, inertia_zz (both quads), 0.1..10",
    )
    cable_length: float = param(1.0, ge=0.1, le=10.0, doc="factor on cable_length, 0.1..10")
    thrust_coefficient: float = param(
        1.0, ge=0.1, le=10.0, doc="factor on thrust_coefficient k_F, 0.1..10"
    )
    moment_coefficient: float = param(
        1.0, ge=0.1, le=10.0, doc="factor on horizontal_coefficient k_M, 0.1..10"
    )

    def parameters(self, vehicle) -> PlantParameters:
        """The plant of VehicleParams ``vehicle`` scaled by these factors."""
        v = vehicle
        nominal_inertia = (v.inertia_xx, v.inertia_yy, v.inertia_zz)
        return PlantParameters(
            quad_mass=tuple(v.quad_mass * f for f in self.quad_mass),
            payload_mass=v.payload_mass * self.payload_mass,
            inertia=tuple(i * f for i, f in zip(nominal_inertia, self.quad_inertia, strict=True)),
            gravity=v.gravity,
            arm_length=v.arm_length,
            cable_length=v.cable_length * self.cable_length,
            thrust_coefficient=v.thrust_coefficient * self.thrust_coefficient,
            horizontal_coefficient=v.horizontal_coefficient * self.moment_coefficient,
            rotor_speed_min=v.rotor_speed_min,
            rotor_speed_max=v.rotor_speed_max,
        )

    @property
    def nominal(self) -> bool:
        """True when every factor is 1 (the plant is vehicle.toml)."""
        return self == PlantConfig()


@dataclass(frozen=True)
class PhysicsConfig:
    """Integration and cable-constraint settings."""

    physics_rate_hz: int = param(units="Hz", ge=1, doc="fixed RK4 step rate")
    motor_time_constant_s: float = param(
        units="s", ge=0, doc="first-order rotor-speed lag; 0 = speeds follow commands at once"
    )
    drift_velocity_gain_per_s: float = param(
        units="1/s", ge=0, doc="Baumgarte gain on the cable-length rate (2 zeta omega)"
    )
    drift_position_gain_per_s2: float = param(
        units="1/s^2", ge=0, doc="Baumgarte gain on the cable-length error (omega^2)"
    )

    def __post_init__(self) -> None:
        tau = self.motor_time_constant_s
        if 0.0 < tau < 1.0 / self.physics_rate_hz:
            raise ValueError(
                f"motor_time_constant_s: {tau} s is below one physics step "
                f"(1/physics_rate_hz = {1.0 / self.physics_rate_hz} s); use 0 or a longer lag"
            )


@dataclass(frozen=True)
class InitialConfig:
    """Trim pose at rest: the payload position and the two cables' angles (paper eq. 1)."""

    payload_position_m: Vec3 = param(units="m", doc="payload, world frame")
    alpha_deg: tuple[float, float] = param(
        units="deg", ge=0, le=180, doc="cable angles alpha_1, alpha_2"
    )
    beta_deg: tuple[float, float] = param(
        units="deg", ge=-89, le=89, doc="cable angles beta_1, beta_2"
    )

    def __post_init__(self) -> None:
        rho = cable_directions(self.alpha_deg, self.beta_deg)
        # The payload hangs at rest iff T1 rho1 + T2 rho2 = e3 m_P g has T >= 0.
        tension, *_ = np.linalg.lstsq(rho.T, np.array([0.0, 0.0, 1.0]), rcond=None)
        residual = float(np.linalg.norm(rho.T @ tension - np.array([0.0, 0.0, 1.0])))
        if residual > 1e-9 or np.any(tension < 0.0):
            raise ValueError(
                "alpha_deg, beta_deg: the cables cannot hold the payload at rest "
                "(they must lie in one vertical plane on either side of it)"
            )


@dataclass(frozen=True)
class DivergenceConfig:
    """Limits that end a run (docs/architecture.md, Conventions)."""

    max_tilt_deg: float = param(units="deg", gt=0, le=180, doc="quad body z vs world z")
    max_cable_beta_deg: float = param(units="deg", gt=0, le=90, doc="|beta| of either cable")
    geofence_min_m: Vec3 = param(units="m", doc="box lower corner, world")
    geofence_max_m: Vec3 = param(units="m", doc="box upper corner, world")

    def __post_init__(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.geofence_min_m, self.geofence_max_m, strict=True)):
            if lo >= hi:
                raise ValueError(
                    f"geofence_min_m[{i}] = {lo} must be below geofence_max_m[{i}] = {hi}"
                )


@dataclass(frozen=True)
class DisturbanceConfig:
    """Wind, gusts and published-state noise; all zero (off) by default."""

    wind_force_payload_n: Vec3 = param(units="N", doc="constant, world frame")
    wind_force_quad_n: Vec3 = param(units="N", doc="constant, on each quad")
    gust_force_std_n: float = param(
        units="N", ge=0, doc="stationary std of the gust force per axis and body (0 = off)"
    )
    gust_time_constant_s: float = param(
        units="s", gt=0, doc="correlation time of the Gauss-Markov gusts"
    )
    gust_seed: int = param(ge=0, doc="seed of the gust sequence")
    noise_seed: int = param(ge=0, doc="seed of the published-state noise")
    position_noise_std_m: float = param(units="m", ge=0, doc="on published positions")
    velocity_noise_std_m_s: float = param(units="m/s", ge=0, doc="on published velocities")
    attitude_noise_std_rad: float = param(
        units="rad", ge=0, doc="small body-frame rotation per axis on published quaternions"
    )
    body_rate_noise_std_rad_s: float = param(units="rad/s", ge=0, doc="on published body rates")


@dataclass(frozen=True)
class NodeConfig:
    """The process shell's command timeout and publication rates (sim/node.py).

    The clock mode and the lockstep paces are shared with tandem-fc and live in
    ``config/timing.toml`` (common.timing), not here.
    """

    MOVED_KEYS: ClassVar[dict[str, str]] = {"idle_speed_factor": "timing.toml (idle_speed_factor)"}

    command_timeout_s: float = param(
        units="s", gt=0, doc="lockstep: wall time to wait for a command before the failsafe"
    )
    state_rate_hz: float = param(units="Hz", gt=0, doc="real-time state publication rate")
    truth_rate_hz: float = param(
        units="Hz", ge=50, doc="truth samples for metrics (TANDEM_TRUTH_SAMPLES), both clocks"
    )
    heartbeat_rate_hz: float = param(units="Hz", gt=0, doc="HEARTBEAT rate")
    esc_timeout_s: float = param(
        units="s", gt=0, doc="real time: no rotor command this long stops the rotors (ESCs)"
    )


@dataclass(frozen=True)
class ImuConfig:
    """Each quad's IMU (sim/sensors.py): gyro and accelerometer in the body frame (FLU), white
    noise plus a bias (a turn-on value drawn per axis at every start and reset, then a random
    walk). Defaults: the Gazebo/PX4 iris noise model, at PX4's IMU_GYRO_RATEMAX."""

    rate_hz: int = param(
        400, units="Hz", ge=1, le=10_000,
        doc="samples per second (a whole multiple of timing.toml actuator_rate_hz)",
    )  # fmt: skip
    gyro_noise_density: float = param(
        1.87e-4, units="rad/s/sqrt(Hz)", ge=0,
        doc="gyro white noise; per-sample std = density * sqrt(rate_hz)",
    )  # fmt: skip
    gyro_random_walk: float = param(
        3.9e-5, units="rad/s^2/sqrt(Hz)", ge=0,
        doc="gyro bias random walk; per-sample step std = random_walk * sqrt(1 / rate_hz)",
    )  # fmt: skip
    gyro_turn_on_bias: float = param(
        0.0087, units="rad/s", ge=0, doc="std of the gyro bias per axis at start and reset"
    )
    accel_noise_density: float = param(
        1.86e-3, units="m/s^2/sqrt(Hz)", ge=0,
        doc="accelerometer white noise; per-sample std = density * sqrt(rate_hz)",
    )  # fmt: skip
    accel_random_walk: float = param(
        6.0e-3, units="m/s^3/sqrt(Hz)", ge=0,
        doc="accelerometer bias random walk; per-sample step std = random_walk * sqrt(1 / rate_hz)",
    )  # fmt: skip
    accel_turn_on_bias: float = param(
        0.196, units="m/s^2", ge=0, doc="std of the accelerometer bias per axis at start and reset"
    )


@dataclass(frozen=True)
class MocapConfig:
    """Motion capture (sim/sensors.py): each quad's position and attitude and the payload
    marker's position, captured on the grid k / rate_hz of sim time, delivered latency_s
    later. A frame in a dropout is still sent, the lost bodies' bits cleared and NaN."""

    rate_hz: int = param(
        100, units="Hz", ge=1, le=1000,
        doc="frames per second (must divide [sensors.imu] rate_hz: captures on the IMU's grid)",
    )  # fmt: skip
    latency_s: float = param(
        0.007, units="s", ge=0, le=1.0, doc="capture to delivery (Qualisys: 6-7 ms)"
    )
    position_noise_std_m: float = param(
        0.0005, units="m", ge=0, doc="white noise per axis on every measured position"
    )
    attitude_noise_std_deg: float = param(
        0.1, units="deg", ge=0, le=30,
        doc="std per body axis of a small random rotation applied to each measured attitude",
    )  # fmt: skip
    payload_marker: bool = param(
        True, doc="the payload carries a marker; false = it is never visible (NaN, bit clear)"
    )
    dropout_probability: float = param(
        0.0, ge=0, le=1, doc="probability that a frame starts a dropout of a body (per body)"
    )
    dropout_length_s: float = param(
        0.1, units="s", gt=0, doc="length of a random dropout (frames captured in it are lost)"
    )
    dropouts: tuple[tuple[float, float], ...] = param(
        (), units="s", ge=0,
        doc="scheduled dropouts of every body: [[start_s, duration_s], ...] of sim time",
    )  # fmt: skip
    outlier_probability: float = param(
        0.0, ge=0, le=1, doc="probability that a visible body's position is an outlier (per body)"
    )
    outlier_size_m: float = param(
        0.05, units="m", ge=0, doc="an outlier's position error (random direction)"
    )

    def __post_init__(self) -> None:
        for i, (_start, duration) in enumerate(self.dropouts):
            if duration <= 0:
                raise ValueError(
                    f"dropouts[{i}]: duration {duration} s must be > 0 ([start_s, duration_s])"
                )


@dataclass(frozen=True)
class SensorsConfig:
    """The simulator's sensor models (timing.toml ``sensors = "simulated"``): each quad's IMU
    and motion capture, seeded: a lockstep flight gives the same frames for the same seed."""

    seed: int = param(3, ge=0, doc="seed of every sensor's noise (one stream per sensor)")
    imu: ImuConfig = param(ImuConfig(), doc="each quad's IMU")
    mocap: MocapConfig = param(MocapConfig(), doc="motion capture")

    def __post_init__(self) -> None:
        if self.imu.rate_hz % self.mocap.rate_hz:
            raise ValueError(
                f"mocap.rate_hz: {self.mocap.rate_hz} Hz must divide imu.rate_hz "
                f"({self.imu.rate_hz} Hz): captures lie on the IMU's sample grid"
            )

    def check_timing(self, timing, where: str = "sim.toml") -> None:
        """ConfigError unless the IMU's rate is a whole multiple of timing.toml
        ``actuator_rate_hz`` and a lockstep step's frames fit TANDEM_SENSOR_TICK's counts
        (255); ``where`` names the file."""
        per_step = self.imu.rate_hz / timing.actuator_rate_hz
        if round(per_step) < 1 or abs(per_step - round(per_step)) > 1e-9:
            raise ConfigError(
                f"{where}: sensors.imu.rate_hz: {self.imu.rate_hz} Hz must be a whole multiple "
                f"of timing.toml actuator_rate_hz ({timing.actuator_rate_hz:g} Hz)"
            )
        if 2 * round(per_step) > 255:
            raise ConfigError(
                f"{where}: sensors.imu.rate_hz: {self.imu.rate_hz} Hz gives "
                f"{2 * round(per_step)} IMU frames per step at timing.toml actuator_rate_hz "
                f"{timing.actuator_rate_hz:g} Hz (at most 255: TANDEM_SENSOR_TICK imu_count)"
            )


@dataclass(frozen=True)
class SimConfig:
    """All simulator settings (``config/sim.toml``)."""

    physics: PhysicsConfig = param()
    initial: InitialConfig = param()
    divergence: DivergenceConfig = param()
    disturbances: DisturbanceConfig = param()
    node: NodeConfig = param()
    plant: PlantConfig = param(PlantConfig(), doc="the simulated vehicle; absent = vehicle.toml")
    sensors: SensorsConfig = param(
        SensorsConfig(), doc="sensor models (timing.toml sensors = simulated); absent = defaults"
    )


def cable_directions(alpha_deg, beta_deg) -> np.ndarray:
    """Unit vectors payload -> quad k (2,3), rho_k = [-sin b, -cos a cos b, sin a cos b]."""
    a = np.radians(np.asarray(alpha_deg, dtype=float))
    b = np.radians(np.asarray(beta_deg, dtype=float))
    return np.stack([-np.sin(b), -np.cos(a) * np.cos(b), np.sin(a) * np.cos(b)], axis=1)


def load_sim_config(config_dir: str | Path | None = None, preset: str | None = None) -> SimConfig:
    """Load ``sim.toml`` from ``config_dir`` (default: the project config directory)."""
    return load_file(config_dir, "sim.toml", SimConfig, preset=preset)
