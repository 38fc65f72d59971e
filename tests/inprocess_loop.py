"""In-process closed loop for control experiments and fast tests: the simulator's plant
(sim.plant, with its own [plant] factors and disturbances) flown by the flight package's
controller through the fc's estimator, at the controller period, no bus.

Truth is sampled every ``truth_period_s`` (default 20 ms, the >= 50 Hz of the issue).

``lead_s`` > 0 emulates the real-time clock (``up --realtime``): each command takes effect on
the 0.2 s grid, the state it answers is the plant's ``lead_s`` earlier, and the controller
solves for that state predicted to the apply time by the fc's own real-time predictor
(flight.rt_schedule.CommandSchedule.predict_to with the law's own predictor, as the fc; with
``rt_model`` False, or a law without one, flight.run's RK4 nominal model: the fc before). The
law's observer learns from the measured states, each against its prediction from the last
(flight.pilot, as the fc).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from common.bounds import load_bounds
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.estimator import paper_state
from flight.laws import build_laws
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.rt_schedule import CommandSchedule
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


def rt_predictor(vehicle):
    """flight.run's real-time delay compensation: RK4 (1 ms) on the nominal model."""
    model = PaperModel(vehicle)

    def predict(x, u, duration_s):
        steps = max(1, math.ceil(duration_s / 1e-3))
        h = duration_s / steps
        return model.simulate(x, u, steps * h, h)

    return predict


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
    lead_s: float = 0.0,
    rt_model: bool = True,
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

    lead_sub = round(lead_s / truth_period_s)
    if lead_s and not (0 < lead_sub < sub and abs(lead_sub * truth_period_s - lead_s) < 1e-9):
        raise ValueError("lead_s must be a whole number of truth periods inside one period")
    schedule = CommandSchedule(DT, lead_s, rt_predictor(vehicle))

    def measured(s):
        return paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates,
                           s.payload_pos, s.payload_vel)  # fmt: skip

    record(p.state())
    x = measured(p.published_state())
    state_us = 0
    last: tuple[np.ndarray, int] | None = None  # the last tick's measured state and its time
    for k in range(round(duration_s / DT)):
        apply_us = round(k * DT * 1e6)
        learn = True
        if apply_us > state_us and schedule.sent:
            predictor = law.predictor if rt_model else None
            if predictor is not None:
                if last is not None:
                    x_last, last_us = last
                    predicted = schedule.predict_to(x_last, last_us, state_us, predictor)
                    law.observe(x, predicted, (state_us - last_us) * 1e-6)
                last, learn = (x, state_us), False
            x = schedule.predict_to(x, state_us, apply_us, predictor)
        u = law.control(x, sample, k * DT, u_prev, learn=learn).u
        schedule.record(apply_us, u, state_us)
        p.set_rotor_speeds(u)
        rot.append(u)
        u_prev = u
        for i in range(sub):
            div = p.advance(truth_period_s)
            if div is not None:
                diverged = f"{div.reason} at {div.time_s:.2f} s"
                break
            record(p.state())
            if i == sub - 1 - lead_sub:  # the state the next tick answers
                s = p.published_state()
                x, state_us = measured(s), round(s.time_s * 1e6)
        if diverged:
            break
    pay, quads = np.array(pay), np.array(quads)
    reference = np.array(ref)
    reference[:, 0] = np.maximum(reference[:, 0], bounds.payload_x_min_m)
    a, b = cable_angles(quads, pay)
    return Flight(np.array(ts), pay, reference, np.degrees(a), np.degrees(b), np.array(rot),
                  diverged, duration_s)  # fmt: skip
