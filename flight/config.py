"""Controller configuration (``config/controller.toml``) as frozen dataclasses.

Angles are degrees in the file (field names end in ``_deg``) and radians through the
``*_rad`` properties; everything else is SI. State order is the paper's 26-state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from common.config import default_config_dir, load_config, param

N_STATES = 26
N_INPUTS = 8

StateWeights = tuple[(float,) * N_STATES]
InputWeights = tuple[(float,) * N_INPUTS]


@dataclass(frozen=True)
class StateBounds:
    """The paper's state bounds, enforced softly (slacks) by the MPC."""

    payload_x_min_m: float = param(units="m", doc="x_P >= this")
    alpha_min_deg: float = param(units="deg", gt=0, lt=180, doc="lower cable alpha")
    alpha_max_deg: float = param(units="deg", gt=0, lt=180, doc="upper cable alpha")
    beta_abs_min_deg: float = param(
        units="deg", ge=0, lt=90, doc="beta1 in [min,max], beta2 in [-max,-min]"
    )
    beta_abs_max_deg: float = param(units="deg", gt=0, lt=90, doc="upper |beta|")
    tightening_deg: float = param(
        units="deg", ge=0, doc="margin the QP keeps inside the alpha and beta bands"
    )

    def __post_init__(self) -> None:
        if self.alpha_min_deg >= self.alpha_max_deg:
            raise ValueError("bounds.alpha_min_deg must be below bounds.alpha_max_deg")
        if self.beta_abs_min_deg >= self.beta_abs_max_deg:
            raise ValueError("bounds.beta_abs_min_deg must be below bounds.beta_abs_max_deg")
        narrowest = min(
            self.alpha_max_deg - self.alpha_min_deg, self.beta_abs_max_deg - self.beta_abs_min_deg
        )
        if 2 * self.tightening_deg >= narrowest:
            raise ValueError("bounds.tightening_deg must be below half the narrowest band")

    @property
    def alpha_min_rad(self) -> float:
        return math.radians(self.alpha_min_deg)

    @property
    def alpha_max_rad(self) -> float:
        return math.radians(self.alpha_max_deg)

    @property
    def beta_abs_min_rad(self) -> float:
        return math.radians(self.beta_abs_min_deg)

    @property
    def beta_abs_max_rad(self) -> float:
        return math.radians(self.beta_abs_max_deg)

    @property
    def tightening_rad(self) -> float:
        return math.radians(self.tightening_deg)


@dataclass(frozen=True)
class Envelope:
    """Our flight envelope on top of the paper's bounds (DESIGN.md section 5)."""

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
class SolverSettings:
    """piqp SparseSolver settings."""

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
class ControllerConfig:
    """The flight controller: which law, its period, horizon, weights, bounds and solver."""

    controller: Literal["mpc", "lqr"] = param(doc="control law")
    dt_s: float = param(units="s", gt=0, doc="controller period Ts")
    horizon: int = param(units="ticks", ge=1, doc="MPC prediction horizon N")
    q_diag: StateWeights = param(units="SI state units^-2", ge=0, doc="stage state weight Q")
    qf_diag: StateWeights = param(units="SI state units^-2", ge=0, doc="terminal weight Qf")
    r_diag: InputWeights = param(
        units="(rad/s)^-2", gt=0, doc="weight R on rotor-speed deviations from trim"
    )
    bounds: StateBounds = param()
    envelope: Envelope = param()
    slack: SlackPenalty = param()
    solver: SolverSettings = param()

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


def load_controller_config(
    config_dir: str | Path | None = None, preset: str | None = None
) -> ControllerConfig:
    """Load ``controller.toml`` from ``config_dir`` (default: the project config directory)."""
    directory = Path(config_dir) if config_dir is not None else default_config_dir()
    return load_config(directory / "controller.toml", ControllerConfig, preset=preset)
