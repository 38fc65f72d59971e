"""In-process closed loop for control experiments and fast tests: the simulator's plant
(sim.plant, with its own [plant] factors and disturbances) flown by the flight package's
controller through the fc's estimator, at the controller period, no bus.

Truth is sampled every ``truth_period_s`` (default 20 ms, the >= 50 Hz of the issue).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from common.bounds import load_bounds
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.estimator import paper_state
from flight.laws import build_laws
from flight.linearize import discrete_model
from ground.trajectories import Blended, Figure8, Hold, Spiral
from messages.state import cable_angles
from sim.config import load_sim_config
from sim.plant import Plant

DT = 0.2


@dataclass
class Flight:
    t_s: np.ndarray  # (K,) truth sample times
    payload: np.ndarray  # (K, 3)
    reference: np.ndarray  # (K, 3) clipped reference
    alpha_deg: np.ndarray  # (K, 2)
    beta_deg: np.ndarray  # (K, 2)
    rotors: np.ndarray  # (T, 8) per tick
    diverged: str | None
    duration_s: float

    @property
    def completed(self) -> bool:
        return self.diverged is None

    def last10(self) -> np.ndarray:
        return self.t_s >= self.duration_s - 10.0

    @property
    def rmse_last10_m(self) -> float:
        e = (self.payload - self.reference)[self.last10()]
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    @property
    def mean_offset_m(self) -> float:
        e = (self.payload - self.reference)[self.last10()]
        return float(np.linalg.norm(e.mean(axis=0)))


def trajectory(name: str, duration_s: float = 30.0):
    start = (0.0, 0.0, 0.0)
    if name == "spiral":
        return Blended(Spiral(duration_s=duration_s), start)
    if name == "figure8":
        return Blended(Figure8(duration_s=duration_s), start)
    return Hold(start, duration_s)


def fly(
    traj: str = "spiral",
    plant: dict | None = None,
    disturbances: dict | None = None,
    motor_tau_s: float = 0.0,
    duration_s: float = 30.0,
    preset: str | None = None,
    controller: str = "mpc",
    truth_period_s: float = 0.02,
    cfg=None,
) -> Flight:
    """Fly ``traj`` ("spiral", "figure8" blended from the start point, or "hover") on the
    simulator's plant with ``plant`` factors, ``disturbances`` and motor lag changed, by the
    fc's ``controller`` law built from ``cfg`` (default: controller.toml with ``preset``)."""
    vehicle = load_vehicle()
    sim_cfg = load_sim_config()
    sim_cfg = dataclasses.replace(
        sim_cfg,
        plant=dataclasses.replace(sim_cfg.plant, **(plant or {})),
        disturbances=dataclasses.replace(sim_cfg.disturbances, **(disturbances or {})),
        physics=dataclasses.replace(sim_cfg.physics, motor_time_constant_s=motor_tau_s),
    )
    cfg = cfg or load_controller_config(preset=preset)
    dm = discrete_model(vehicle, DT)
    law = build_laws(dm, cfg, vehicle)[controller]
    bounds = load_bounds()
    p = Plant(vehicle, sim_cfg)
    sample = trajectory(traj, duration_s).sample
    u_prev = p.trim_rotor_speeds.copy()
    sub = round(DT / truth_period_s)
    ts, pay, ref, quads, rot = [], [], [], [], []
    diverged = None

    def record(s):
        ts.append(s.time_s)
        pay.append(s.payload_pos.copy())
        ref.append(sample(s.time_s)[0])
        quads.append(s.quad_pos.copy())

    record(p.state())
    for k in range(round(duration_s / DT)):
        s = p.published_state()
        x = paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates,
                        s.payload_pos, s.payload_vel)  # fmt: skip
        u = law.control(x, sample, k * DT, u_prev).u
        p.set_rotor_speeds(u)
        rot.append(u)
        u_prev = u
        for _ in range(sub):
            div = p.advance(truth_period_s)
            if div is not None:
                diverged = f"{div.reason} at {div.time_s:.2f} s"
                break
            record(p.state())
        if diverged:
            break
    pay, quads = np.array(pay), np.array(quads)
    reference = np.array(ref)
    reference[:, 0] = np.maximum(reference[:, 0], bounds.payload_x_min_m)
    a, b = cable_angles(quads, pay)
    return Flight(np.array(ts), pay, reference, np.degrees(a), np.degrees(b), np.array(rot),
                  diverged, duration_s)  # fmt: skip
