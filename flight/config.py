"""Controller configuration (``config/controller.toml``) as frozen dataclasses.

Angles are degrees in the file (field names end in ``_deg``) and radians through the
``*_rad`` properties; everything else is SI. State order is the paper's 26-state.

Not here, so that no value is written twice: the controller period is ``control_period_s``
of ``config/timing.toml`` (:func:`common.timing.load_timing`), and the paper's state bounds
are ``config/bounds.toml`` (:mod:`common.bounds`), which :func:`load_controller_config`
attaches as ``cfg.bounds``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from common.bounds import StateBounds, load_bounds
from common.config import ConfigError, config_path, load_config, param

N_STATES = 26
N_INPUTS = 8

StateWeights = tuple[(float,) * N_STATES]
InputWeights = tuple[(float,) * N_INPUTS]


@dataclass(frozen=True)
class Envelope:
    """Our flight envelope on top of the paper's bounds (docs/architecture.md, Measured facts)."""

    enabled: bool = param(doc="apply the envelope (the paper preset turns it off)")
    yaw_max_deg: float = param(units="deg", gt=0, lt=180, doc="soft |psi| on both quads")
    roll_pitch_rate_max_rad_s: float = param(
        units="rad/s", gt=0, doc="soft |dphi|, |dtheta| on both quads"
    )
    rotor_step_max_rad_s: float = param(
        units="rad/s", gt=0, doc="hard per-tick |w_k - w_(k-1)| on every rotor"
    )

    @property
    def yaw_max_rad(self) -> float:
        return math.radians(self.yaw_max_deg)


@dataclass(frozen=True)
class SlackPenalty:
    """Cost of a soft-bound violation s >= 0: l1_weight * s + quadratic_weight * s^2."""

    l1_weight: float = param(units="1/unit of the bounded state", ge=0)
    quadratic_weight: float = param(units="1/unit^2 of the bounded state", gt=0)


@dataclass(frozen=True)
class OffsetFree:
    """Offset-free MPC (disturbance observer + target calculation, flight/observer.py and
    flight/target.py): the disturbance d and the input target handed to MpcController.solve."""

    enabled: bool = param(doc="estimate d and the target (the paper preset turns it off)")
    disturbance_time_constant_s: float = param(
        units="s", gt=0, doc="time constant of the disturbance estimate's filter"
    )
    max_innovation: float = param(
        units="SI units of a generalized acceleration", gt=0, doc="innovation clip per tick"
    )
    target_band_margin_deg: float = param(
        units="deg",
        ge=0,
        doc="the target's cable angles stay this far inside the QP's alpha/beta bands; a rest"
        " point that needs more moves the QP's bands by the excess (flight/target.py)",
    )

    @property
    def target_band_margin_rad(self) -> float:
        return math.radians(self.target_band_margin_deg)


@dataclass(frozen=True)
class SafetySet:
    """The safety set as soft QP rows in place of the paper's alpha/beta bands
    (flight/safety_rows.py); limits with a margin over limits.toml's."""

    enabled: bool = param(
        doc="constrain the safety set instead of the alpha/beta bands (false: the bands, as"
        " the paper; the paper and held presets turn it off)"
    )
    quad_separation_min_m: float = param(units="m", gt=0, doc="the quads' centres apart")
    cable_clearance_min_m: float = param(units="m", gt=0, doc="a quad from the other cable")
    cable_tension_min_n: float = param(units="N", ge=0, doc="both cables taut")
    tilt_max_deg: float = param(units="deg", gt=0, lt=90, doc="each quad's tilt")
    payload_below_min_m: float = param(units="m", doc="the payload below each quad")
    cable_angle_span_deg: float = param(
        units="deg",
        gt=0,
        doc="soft |alpha - alpha_trim|, |beta - beta_trim| on both cables: where the linear"
        " model about trim holds (not a safety limit)",
    )

    target_angle_span_deg: float = param(
        3.0,
        units="deg",
        gt=0,
        doc="the offset-free target's cable angles within this of trim (below"
        " cable_angle_span_deg); a rest point outside moves the QP's coordinates by the excess",
    )

    def __post_init__(self) -> None:
        if self.target_angle_span_deg >= self.cable_angle_span_deg:
            raise ValueError(
                f"safety.target_angle_span_deg: {self.target_angle_span_deg} deg must be below"
                f" safety.cable_angle_span_deg ({self.cable_angle_span_deg:g} deg)"
            )

    @property
    def cable_angle_span_rad(self) -> float:
        return math.radians(self.cable_angle_span_deg)

    @property
    def tilt_max_rad(self) -> float:
        return math.radians(self.tilt_max_deg)


@dataclass(frozen=True)
class InnerLoopSettings:
    """The fast loop under the MPC (flight/inner_loop.py): a discrete LQR at the actuator rate
    of timing.toml that keeps the vehicle on the MPC's plan between ticks."""

    enabled: bool = param(
        doc="track the plan between ticks (false: the tick's rotor speeds are held, as the"
        " paper; the paper preset turns it off)"
    )
    q_diag: StateWeights = param(
        units="SI state units^-2", ge=0, doc="inner LQR weight on the deviation from the plan"
    )
    r_diag: InputWeights = param(
        units="(rad/s)^-2", gt=0, doc="inner LQR weight on the rotor-speed correction"
    )
    max_correction_rad_s: float = param(
        units="rad/s", gt=0, doc="largest change the inner loop makes to the plan's rotor speeds"
    )
    rotor_lag_s: float = param(
        0.0, units="s", ge=0, doc="rotor time constant of the gain's model (0: the paper's, no lag)"
    )
    force_time_constant_s: float = param(
        0.0, units="s", ge=0, doc="filter of the body-force estimate fed forward (0: off)"
    )
    rest_limit_deg: float = param(
        3.0, units="deg", gt=0, doc="largest angle shift of the force feedforward's rest point"
    )
    tube_reset_m: float = param(
        0.0, units="m", ge=0, doc="plan from the loop's nominal; restart it past this (0: off)"
    )
    disturbance_time_constant_s: float = param(
        0.0, units="s", ge=0, doc="the MPC's disturbance filter under it (0: [offset_free]'s)"
    )

    @property
    def rest_limit_rad(self) -> float:
        return math.radians(self.rest_limit_deg)


@dataclass(frozen=True)
class EstimatorSettings:
    """The fc's EKF (flight/ekf.py) when it flies on sensors (timing.toml ``sensors =
    "simulated"``): the sensors' rates and the noise it assumes. Densities are per sqrt(Hz)."""

    imu_rate_hz: float = param(
        units="Hz", gt=0, le=2000, doc="the IMU's sample rate (sim.toml [sensors.imu] rate_hz)"
    )
    estimate_rate_hz: float = param(
        units="Hz", gt=0, le=1000, doc="TANDEM_ESTIMATE publication rate (recorded)"
    )
    gyro_noise_density: float = param(units="rad/s/sqrt(Hz)", gt=0, doc="gyro white noise")
    gyro_bias_random_walk: float = param(
        units="rad/s^2/sqrt(Hz)", ge=0, doc="gyro bias random walk"
    )
    gyro_bias_initial_std: float = param(units="rad/s", gt=0, doc="gyro turn-on bias spread")
    accelerometer_noise_density: float = param(
        units="m/s^2/sqrt(Hz)", gt=0, doc="accelerometer white noise (as fused: model error in)"
    )
    accelerometer_bias_random_walk: float = param(
        units="m/s^3/sqrt(Hz)", ge=0, doc="accelerometer bias random walk"
    )
    accelerometer_bias_initial_std: float = param(
        units="m/s^2", gt=0, doc="accelerometer turn-on bias spread"
    )
    accelerometer_with_marker: bool = param(
        doc="fuse the accelerometer when the filter starts with the payload marker too"
    )
    accelerometer_every: int = param(
        ge=1, le=100, doc="fuse every n-th accelerometer sample (1 = each, at the IMU rate)"
    )
    mocap_position_std_m: float = param(units="m", gt=0, doc="motion-capture position noise")
    mocap_attitude_std_deg: float = param(
        units="deg", gt=0, doc="motion-capture attitude noise per axis"
    )
    accel_noise_payload: float = param(
        units="m/s^2/sqrt(Hz)", gt=0, doc="process noise: white acceleration of the payload"
    )
    accel_noise_cable: float = param(
        units="rad/s^2/sqrt(Hz)", gt=0, doc="process noise: of the cable angles"
    )
    accel_noise_payload_no_marker: float = param(
        units="m/s^2/sqrt(Hz)", gt=0, doc="the same, started without the payload marker"
    )
    accel_noise_cable_no_marker: float = param(
        units="rad/s^2/sqrt(Hz)", gt=0, doc="the same, started without the payload marker"
    )
    accel_noise_attitude: float = param(
        units="rad/s^2/sqrt(Hz)", gt=0, doc="process noise: of the Euler angles"
    )
    disturbance_random_walk: float = param(
        units="m/s^2/sqrt(s) or rad/s^2/sqrt(s)",
        gt=0,
        doc="random walk of the estimated generalized-acceleration disturbance (model error)",
    )
    disturbance_random_walk_no_marker: float = param(
        units="m/s^2/sqrt(s) or rad/s^2/sqrt(s)",
        gt=0,
        doc="the same, started without the payload marker",
    )
    disturbance_initial_std: float = param(
        units="m/s^2 or rad/s^2",
        gt=0,
        doc="first estimate's disturbance spread, the payload marker seen at the start",
    )
    disturbance_initial_std_no_marker: float = param(
        units="m/s^2 or rad/s^2",
        gt=0,
        doc="the same without the marker (a disturbance could hold an unseen payload offset)",
    )
    initial_position_std_m: float = param(units="m", gt=0, doc="first estimate's spread")
    initial_angle_std_deg: float = param(units="deg", gt=0, doc="first estimate's spread")
    initial_rate_std: float = param(units="m/s or rad/s", gt=0, doc="first estimate's spread")
    gate_quad: float = param(
        gt=0, doc="innovation gate of a quad's 6-dof pose (chi-square; 22.46 = 99.9 %)"
    )
    gate_payload: float = param(
        gt=0, doc="innovation gate of the payload marker's position (16.27 = 99.9 %)"
    )
    gate_accelerometer: float = param(
        gt=0, doc="innovation gate of both quads' accelerometers, 6 dof (22.46 = 99.9 %)"
    )
    mocap_timeout_s: float = param(
        units="s", gt=0, doc="no motion capture fused for this long: flagged and announced"
    )
    quad_mass_initial_std: float = param(
        units="kg", gt=0, doc="first estimate's spread of the quads' mass (vehicle.toml's)"
    )
    quad_mass_random_walk: float = param(
        units="kg/sqrt(s)", ge=0, doc="random walk of the estimated quads' mass"
    )
    disturbance_random_walk_max: float = param(
        units="m/s^2/sqrt(s) or rad/s^2/sqrt(s)",
        gt=0,
        doc="the largest the disturbance's walk adapts to when the motion capture's innovations "
        "run above disturbance_adapt_level (with the payload marker; = the walk: no adaptation)",
    )
    disturbance_adapt_level: float = param(
        gt=0, doc="mocap NIS per degree of freedom above which the disturbance's walk grows"
    )
    disturbance_adapt_time_s: float = param(
        units="s", gt=0, doc="how fast the walk adapts: e-folds per (s x excess NIS per dof)"
    )
    gate_reset_s: float = param(
        units="s",
        gt=0,
        doc="a body rejected by its gate for this long: the filter, not the sensor, is off; "
        "the first estimate's variances are added to its covariance and the frame fused",
    )
    history_s: float = param(
        units="s", gt=0, le=1.0, doc="how late a motion-capture frame may still be fused"
    )

    @property
    def mocap_attitude_std_rad(self) -> float:
        return math.radians(self.mocap_attitude_std_deg)

    @property
    def initial_angle_std_rad(self) -> float:
        return math.radians(self.initial_angle_std_deg)


@dataclass(frozen=True)
class PiqpSettings:
    """piqp SparseSolver settings for the sparse formulation (flight.mpc.TrackingQp)."""

    kkt_solver: Literal["sparse_multistage", "sparse_ldlt"] = param(doc="piqp KKT backend")
    input_scale: float = param(
        units="1/(rad/s)", gt=0, doc="QP input variable = (w - w_trim) * input_scale"
    )
    eps_abs: float = param(gt=0, lt=1, doc="piqp absolute tolerance")
    eps_rel: float = param(gt=0, lt=1, doc="piqp relative tolerance")
    eps_duality_gap_abs: float = param(gt=0, lt=1, doc="piqp absolute duality-gap tolerance")
    eps_duality_gap_rel: float = param(gt=0, lt=1, doc="piqp relative duality-gap tolerance")
    max_iter: int = param(units="iterations", ge=1, doc="piqp iteration limit")


@dataclass(frozen=True)
class DaqpSettings:
    """DAQP settings for the condensed formulation (flight.qp_condensed.CondensedQp)."""

    input_scale: float = param(
        units="1/(rad/s)", gt=0, doc="QP input variable = (w - w_trim) * input_scale"
    )
    primal_tol: float = param(
        gt=0, lt=1, doc="DAQP primal feasibility tolerance (units of the constraint rows)"
    )
    iter_limit: int = param(units="iterations", ge=1, doc="DAQP iteration limit")


@dataclass(frozen=True)
class ControllerSettings:
    """What ``controller.toml`` holds: the law, QP solver, horizon, weights, margins and
    the solvers' settings."""

    controller: Literal["mpc", "lqr"] = param(doc="control law")
    solver: Literal["daqp", "piqp"] = param(
        doc="MPC QP: condensed on the inputs by DAQP (piqp answers when DAQP fails)"
        " or sparse by piqp alone"
    )
    horizon: int = param(units="ticks", ge=1, doc="MPC prediction horizon N")
    q_diag: StateWeights = param(units="SI state units^-2", ge=0, doc="stage state weight Q")
    qf_diag: StateWeights = param(units="SI state units^-2", ge=0, doc="terminal weight Qf")
    r_diag: InputWeights = param(
        units="(rad/s)^-2", gt=0, doc="weight R on rotor-speed deviations from trim"
    )
    bound_tightening_deg: float = param(
        units="deg", ge=0, doc="margin the QP keeps inside bounds.toml's alpha and beta bands"
    )
    cable_band_widening_deg: float = param(
        units="deg",
        ge=0,
        doc="the QP's alpha/beta bands are bounds.toml's widened by this on each side, then"
        " shrunk by bound_tightening_deg; bounds.toml's bands stay the reported limits",
    )
    envelope: Envelope = param()
    slack: SlackPenalty = param()
    offset_free: OffsetFree = param()
    inner_loop: InnerLoopSettings = param()
    safety: SafetySet = param()
    estimator: EstimatorSettings = param()
    piqp: PiqpSettings = param()
    daqp: DaqpSettings = param()

    @property
    def q(self) -> np.ndarray:
        """Q as a (26, 26) diagonal matrix."""
        return np.diag(self.q_diag)

    @property
    def qf(self) -> np.ndarray:
        """Qf as a (26, 26) diagonal matrix."""
        return np.diag(self.qf_diag)

    @property
    def r(self) -> np.ndarray:
        """R as an (8, 8) diagonal matrix, (rad/s)^-2."""
        return np.diag(self.r_diag)

    @property
    def tightening_rad(self) -> float:
        """``bound_tightening_deg`` in rad."""
        return math.radians(self.bound_tightening_deg)

    @property
    def band_margin_rad(self) -> float:
        """How far inside bounds.toml's alpha/beta bands the QP's bands lie, rad
        (negative: outside): tightening minus widening."""
        return math.radians(self.bound_tightening_deg - self.cable_band_widening_deg)


@dataclass(frozen=True)
class ControllerConfig(ControllerSettings):
    """The flight controller's settings plus the paper's state bounds (from bounds.toml)."""

    bounds: StateBounds = param(doc="the paper's state bounds, loaded from bounds.toml")

    def __post_init__(self) -> None:
        b = self.bounds
        narrowest = min(b.alpha_max_deg - b.alpha_min_deg, b.beta_abs_max_deg - b.beta_abs_min_deg)
        if 2 * self.bound_tightening_deg >= narrowest:
            raise ValueError(
                f"bound_tightening_deg: {self.bound_tightening_deg} deg must be below half the"
                f" narrowest alpha/beta band of bounds.toml ({narrowest:g} deg)"
            )
        qp_band = narrowest + 2 * (self.cable_band_widening_deg - self.bound_tightening_deg)
        if 2 * self.offset_free.target_band_margin_deg >= qp_band:
            raise ValueError(
                f"offset_free.target_band_margin_deg: {self.offset_free.target_band_margin_deg}"
                f" deg must be below half the QP's narrowest alpha/beta band ({qp_band:g} deg)"
            )


def load_controller_config(
    config_dir: str | Path | None = None, preset: str | None = None
) -> ControllerConfig:
    """Load ``controller.toml`` and ``bounds.toml`` from ``config_dir`` (default: the
    project config directory); raises ConfigError naming the file and field."""
    path = config_path(config_dir, "controller.toml")
    settings = load_config(path, ControllerSettings, preset=preset)
    bounds = load_bounds(config_dir)
    values = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)}
    try:
        return ControllerConfig(**values, bounds=bounds)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
