"""The fc's EKF beside its controller in one process, on the simulator's plant and sensor models:
what the estimator makes of a changed plant, and what the closed loop makes of the estimate.

No bus, no processes: sim.plant (sim.toml's plant, disturbances and [sensors], with the
changes below) sampled on the IMU grid, sim.sensors' IMU and motion capture (latency
included), flight.ekf.CableEkf fed as tandem-fc feeds it, and the default controller (the 5 Hz
offset-free MPC and the 100 Hz inner loop, flight.run's) flying the blended trajectory on the
truth or, with ``--closed``, on the estimate. Deterministic; a 30 s flight takes ~10-20 s.
Not the stack (its figures are bench/robustness.py's and bench/estimation.py's): the tool to
find out why a row of them misses, in seconds per try.

Ends with one JSON line: ``tracking_last10_mm`` (payload against the x-clipped reference, last
10 s), ``payload_mm`` / ``velocity_mm_s`` (estimation error RMS after 1 s), ``nees_payload``
/ ``nees_cables`` (flight means, 3 / 4 dof), ``rejected``, ``resets``, ``quad_mass_kg`` (the
filter's at the end), ``disturbance_scale`` (max over the flight), ``diverged``.

    python bench/ekf_offline.py [--traj spiral|figure8|hover] [--closed] [--gust 0.2]
        [--gust-seed 1] [--wind 1.0] [--quad-mass 1.1] [--delay] [--duration 30] [--set key=value]

``--delay``: each command takes effect one actuator period after the state it answers, as in
real time (the estimator told the time it takes effect; the MPC does not predict over it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common.bounds import load_bounds  # noqa: E402
from common.timing import load_timing  # noqa: E402
from common.vehicle import load_vehicle  # noqa: E402
from flight.config import load_controller_config  # noqa: E402
from flight.ekf import CableEkf  # noqa: E402
from flight.estimator import state_of  # noqa: E402
from flight.laws import build_laws  # noqa: E402
from flight.linearize import discrete_model  # noqa: E402
from flight.model import PaperModel  # noqa: E402
from flight.run import build_inner_loop, laws_config  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402
from sim.sensors import SensorSuite  # noqa: E402
from tests.inprocess_loop import trajectory  # noqa: E402

STEP_US = 10_000  # the actuator period (timing.toml's 100 Hz)
TICK_STEPS = 20  # actuator periods per 5 Hz tick
IMU_US = 2_500
SETTLE_S = 1.0
PAYLOAD, VELOCITY, CABLES = [0, 2, 4], [1, 3, 5], [6, 8, 16, 18]


def estimator_settings(base, pairs: list[str]):
    """controller.toml's [estimator] with ``key=value`` changes (numbers, true/false)."""
    changes = {}
    for pair in pairs:
        key, value = pair.split("=", 1)
        kind = type(getattr(base, key))
        changes[key] = value == "true" if kind is bool else kind(float(value))
    return dataclasses.replace(base, **changes)


def fly(args) -> dict:
    vehicle = load_vehicle()
    sim = load_sim_config()
    sim = dataclasses.replace(
        sim,
        disturbances=dataclasses.replace(
            sim.disturbances,
            gust_force_std_n=args.gust,
            gust_seed=args.gust_seed,
            wind_force_payload_n=(args.wind, 0.0, 0.0),
        ),
        plant=dataclasses.replace(sim.plant, quad_mass=(args.quad_mass, args.quad_mass)),
    )
    cfg, timing = load_controller_config(), load_timing()
    dm = discrete_model(vehicle, 0.2)
    law = build_laws(dm, laws_config(cfg, timing), vehicle)["mpc"]  # as tandem-fc
    inner = build_inner_loop(dm, cfg, timing, vehicle)
    plant = Plant(vehicle, sim)
    suite = SensorSuite(sim.sensors, vehicle.gravity)
    ekf = CableEkf(
        estimator_settings(cfg.estimator, args.set), PaperModel(vehicle), dm, IMU_US,
        vehicle.cable_length,
    )  # fmt: skip
    sample = trajectory(args.traj, args.duration).sample
    x_min = load_bounds().payload_x_min_m
    frame = suite.parked(plant.state())
    ekf.add_mocap(frame.time_us, frame.pos, frame.q, frame.visible)
    u = plant.trim_rotor_speeds.copy()
    ekf.add_command(0, u)
    estimate = None
    held = [u]  # --delay: the command computed a period ago
    rows, scale, diverged = [], 1.0, None
    for k in range(round(args.duration * 1e6 / STEP_US)):
        t_us = k * STEP_US
        truth = state_of(plant.state())
        x = estimate.x if (args.closed and estimate is not None) else truth
        if k % TICK_STEPS == 0:  # as tandem-fc's tick (flight.pilot, flight.plan_book)
            mean = inner.applied_mean()
            x_plan = inner.plan_state(x) if law.plans_from_tube else None  # the tube nominal
            u = law.control(x, sample, t_us * 1e-6, u if mean is None else mean, x_plan=x_plan).u
            start = x if x_plan is None else x_plan
            first = inner.start_tick(start, u, law.disturbance(), x=None if args.delay else x)
            u = u if first is None else first  # lockstep: the inner loop's step 0
        else:
            u = inner.command(x, k % TICK_STEPS)
        if args.delay:  # real time: the command for the state at t takes effect at t + h
            held.append(u)
            u = held.pop(0)
        ekf.add_command(t_us, u)
        plant.set_rotor_speeds(u)
        div, samples, _ = plant.advance_recorded(STEP_US * 1e-6, round(1e6 / IMU_US))
        now = t_us + STEP_US
        imu, frames = suite.measure(samples, now)
        for s in imu:
            ekf.add_imu(s.time_us, s.quad, s.gyro_flu, s.accel_flu)
        for f in frames:
            ekf.add_mocap(f.time_us, f.pos, f.q, f.visible)
        estimate = ekf.advance_to(now)
        truth = state_of(plant.state())
        ref = np.array(sample(now * 1e-6)[0], float)
        ref[0] = max(ref[0], x_min)
        rows.append((now * 1e-6, estimate.x - truth, estimate.std, truth[PAYLOAD] - ref))
        scale = max(scale, ekf.disturbance_scale)
        if div is not None:
            diverged = f"{div.reason} at {div.time_s:.2f} s"
            break
    t = np.array([r[0] for r in rows])
    err, std = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    track = np.array([r[3] for r in rows])[t >= args.duration - 10.0]
    settled = t >= SETTLE_S

    def rms_norm(idx) -> float:
        return float(np.sqrt(np.mean(np.sum(err[settled][:, idx] ** 2, axis=1))))

    def nees(idx) -> float:
        return float(np.mean(np.sum((err[settled][:, idx] / std[settled][:, idx]) ** 2, axis=1)))

    return {
        "tracking_last10_mm": round(float(np.sqrt(np.mean(np.sum(track**2, axis=1)))) * 1e3, 3),
        "payload_mm": round(rms_norm(PAYLOAD) * 1e3, 3),
        "velocity_mm_s": round(rms_norm(VELOCITY) * 1e3, 2),
        "nees_payload": round(nees(PAYLOAD), 2),
        "nees_cables": round(nees(CABLES), 2),
        "rejected": ekf.rejected,
        "resets": ekf.resets,
        "quad_mass_kg": round(float(ekf.quad_mass_kg), 4),
        "disturbance_scale": round(scale, 1),
        "diverged": diverged,
        "fed": "estimate" if args.closed else "truth",
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--traj", default="spiral", choices=("spiral", "figure8", "hover"))
    p.add_argument("--closed", action="store_true", help="the controller flies on the estimate")
    p.add_argument("--gust", type=float, default=0.0, help="gust_force_std_n, N")
    p.add_argument("--gust-seed", type=int, default=1)
    p.add_argument("--wind", type=float, default=0.0, help="wind on the payload along x, N")
    p.add_argument("--quad-mass", type=float, default=1.0, help="[plant] quad_mass factor")
    p.add_argument(
        "--delay", action="store_true", help="each command one actuator period after its state"
    )
    p.add_argument("--duration", type=float, default=30.0, help="s")
    p.add_argument("--set", action="append", default=[], help="[estimator] key=value")
    args = p.parse_args()
    print(json.dumps({"args": vars(args), **fly(args)}))


if __name__ == "__main__":
    main()
