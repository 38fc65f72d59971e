"""Vehicle parameters (paper Table II plus our rotor constants), shared by flight and sim.

Loaded from ``config/vehicle.toml``. Frames: world z up, gravity along -z.
Rotor numbering per quad (paper eq. 4-5): rotor 1 at +L_Q e1, 2 at +L_Q e2,
3 at -L_Q e1, 4 at -L_Q e2; the 8-vector of rotor speeds is quad 1's rotors 1-4
then quad 2's rotors 1-4.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from common.config import load_file, param


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the two-quadrotor, one-payload system (SI units)."""

    quad_mass: float = param(units="kg", gt=0, doc="mass of each quadrotor, m_Q")
    payload_mass: float = param(units="kg", gt=0, doc="point-mass payload, m_P")
    inertia_xx: float = param(units="kg m^2", gt=0, doc="quad roll inertia I_Qx")
    inertia_yy: float = param(units="kg m^2", gt=0, doc="quad pitch inertia I_Qy")
    inertia_zz: float = param(units="kg m^2", gt=0, doc="quad yaw inertia I_Qz")
    rotor_inertia: float = param(units="kg m^2", ge=0, doc="rotor inertia I_r (not modelled)")
    gravity: float = param(units="m/s^2", gt=0, doc="gravitational acceleration g, along -z")
    arm_length: float = param(units="m", gt=0, doc="hub to rotor centre, L_Q")
    cable_length: float = param(units="m", gt=0, doc="cable length L_r (both cables)")
    thrust_coefficient: float = param(units="N/(rad/s)^2", gt=0, doc="k_F: thrust = k_F w^2")
    horizontal_coefficient: float = param(
        units="N/(rad/s)^2", ge=0, doc="k_M: in-plane rotor force k_M w^2 of eq. (4) (yaw moment)"
    )
    rotor_speed_min: float = param(units="rad/s", ge=0, doc="lowest rotor speed")
    rotor_speed_max: float = param(units="rad/s", gt=0, doc="highest rotor speed")

    def __post_init__(self) -> None:
        if self.rotor_speed_max <= self.rotor_speed_min:
            raise ValueError("rotor_speed_max must exceed rotor_speed_min")
        hover = self.hover_rotor_speed_floor
        if self.rotor_speed_max <= hover:
            raise ValueError(
                f"rotor_speed_max = {self.rotor_speed_max:g} rad/s cannot trim: hovering needs more "
                f"than {hover:.0f} rad/s per rotor (each quad carries its own weight and half the "
                "payload's: sqrt((quad_mass + payload_mass / 2) gravity / (4 thrust_coefficient)))"
            )

    @property
    def hover_rotor_speed_floor(self) -> float:
        """rad/s a rotor needs at least to hover the system (vertical balance alone; the trim,
        with the cables' horizontal pull, needs more)."""
        weight = (self.quad_mass + self.payload_mass / 2) * self.gravity
        return (weight / (4 * self.thrust_coefficient)) ** 0.5


def load_vehicle(config_dir: str | Path | None = None) -> VehicleParams:
    """Load ``vehicle.toml`` from ``config_dir`` (default: the project config directory)."""
    return load_file(config_dir, "vehicle.toml", VehicleParams)
