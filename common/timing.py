"""The stack's clock settings, shared by tandem-sim and tandem-fc (``config/timing.toml``).

The controller (the MPC) ticks at 1 / ``control_period_s``; rotor commands go to the simulator
at ``actuator_rate_hz`` (the fc's inner loop, flight.inner_loop), and in lockstep the simulator
integrates one actuator period per command, paced at ``speed_factor`` while a mission runs and
at ``idle_speed_factor`` otherwise. ``actuator_rate_hz`` = 1 / ``control_period_s`` is the
paper's architecture: one rotor command per controller tick, held (``--preset paper``).
``sensors`` says what the fc flies on: the simulator's sensor models through its estimator, or
the exact state (the paper's, and both presets').
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from common.config import ConfigError, load_file, param


@dataclass(frozen=True)
class TimingConfig:
    """How simulator time relates to wall time."""

    control_period_s: float = param(
        0.2, units="s", gt=0, le=1.0, doc="controller tick period; one lockstep step"
    )
    actuator_rate_hz: float = param(
        100.0,
        units="Hz",
        gt=0,
        le=1000.0,
        doc="rotor commands per second (the fc's inner loop); lockstep: one simulator step "
        "per command; 1 / control_period_s = one command per tick, held",
    )
    mode: Literal["lockstep", "realtime"] = param(
        "lockstep", doc="lockstep: the sim waits for each tick's command; realtime: wall clock"
    )
    speed_factor: float = param(
        0.0, ge=0, doc="lockstep pace of a mission: 0 = as fast as possible, k = k x wall clock"
    )
    idle_speed_factor: float = param(
        1.0, ge=0, doc="lockstep pace while no mission runs (1 = wall clock, 0 = flat out)"
    )

    sensors: Literal["simulated", "truth"] = param(
        "truth",
        doc="what tandem-fc flies on: simulated = the simulator's sensor models (IMU, motion "
        "capture; sim.toml [sensors]) through the fc's estimator; truth = the simulator's exact "
        "state (TANDEM_SIM_STATE), as the paper",
    )

    def __post_init__(self) -> None:
        steps = self.control_period_s * self.actuator_rate_hz
        if round(steps) < 1 or abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"actuator_rate_hz: {self.actuator_rate_hz} Hz must be a whole "
                f"multiple of the control rate (1 / control_period_s = "
                f"{1 / self.control_period_s:g} Hz)"
            )

    @property
    def actuator_period_s(self) -> float:
        """Seconds between rotor commands (a whole fraction of the control period)."""
        return self.control_period_s / self.actuator_steps

    @property
    def actuator_steps(self) -> int:
        """Rotor commands per controller tick (1: the paper's held command)."""
        return round(self.control_period_s * self.actuator_rate_hz)

    def lockstep_state_gap_s(self, mission: bool | None = None) -> float:
        """The longest wall time between two lockstep states of a healthy simulator, s: one
        control period at the pace (a pace of k holds each state for ``control_period_s /
        k``), never less than one period (flat out: the period). ``mission``: at the
        mission's pace (True) or the idle pace (False); None: at the slower of the two."""
        paces: tuple[float, ...]
        if mission is None:
            paces = (self.speed_factor, self.idle_speed_factor)
        else:
            paces = (self.speed_factor if mission else self.idle_speed_factor,)
        return self.control_period_s / min([k for k in paces if 0 < k < 1], default=1.0)

    def overridden(
        self, mode: Literal["lockstep", "realtime"] | None = None, speed: float | None = None
    ) -> TimingConfig:
        """These settings with a node's ``--mode`` / ``--speed`` arguments applied (None:
        as in the file); ConfigError for a negative speed."""
        timing = self if mode is None else replace(self, mode=mode)
        if speed is None:
            return timing
        if not speed >= 0:
            raise ConfigError(f"--speed: must be >= 0, got {speed}")
        return replace(timing, speed_factor=speed)


def load_timing(config_dir: str | Path | None = None, preset: str | None = None) -> TimingConfig:
    """Load ``timing.toml`` from ``config_dir`` (default: the project config directory), with
    its ``[presets.<preset>]`` applied (the processes' ``--preset``; ConfigError if unknown)."""
    return load_file(config_dir, "timing.toml", TimingConfig, preset=preset)
