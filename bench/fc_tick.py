"""The flight controller's per-tick Python, piece by piece, in one process (issue 14).

Replays the 30 s step-start spiral flown by the default MPC on the paper model: for every
tick, the pieces a lockstep fc tick runs, on that tick's data, each timed alone (best of
``--repeat`` calls, so preemption by other processes drops out) and then as the sum:

  decode     TANDEM_SIM_STATE frame bytes -> message -> SimStateArrays (messages.codec/state)
  estimator  rigid bodies -> the paper's 26-state (flight/estimator.py)
  reference  the MPC's reference over the horizon from an uploaded mission (flight/horizon.py
             on flight.reference.Shifted(MissionReference), as the commander hands it to the law)
  solve      MpcController.solve (the default solver, hot-started along the replay)
  encode     HIL_ACTUATOR_CONTROLS + TANDEM_CONTROLLER_STATUS messages -> frame bytes

Medians over the ticks in microseconds, and one JSON line. The bus put and the thread
wake-ups are not in here (bench/bus_latency.py, bench/sil_rtf.py).

    python bench/fc_tick.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.machine import cpu_model  # noqa: E402
from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.estimator import paper_state, rigid_body_state
from flight.horizon import reference_horizon
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.mpc import MpcController
from flight.offline import fly
from flight.reference import MissionReference, Shifted
from ground.trajectories import Spiral
from messages import keys
from messages.codec import Codec
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays, decode_sim_state, encode_sim_state


def best_us(fn, repeat: int) -> float:
    """Best wall time of ``repeat`` calls of ``fn()``, microseconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def time_pieces(frame, codec, s, reference, t_s, mpc, dm, result, u_max, args) -> dict:
    """The pieces of one tick (see the module docstring), microseconds."""
    pred = np.zeros((3, 16))

    def encode():
        controls = np.zeros(16)
        controls[:8] = result.u / u_max
        codec.encode(mav.MAVLink_hil_actuator_controls_message(
            s.time_usec, controls.tolist(), 0, 1))  # fmt: skip
        codec.encode(mav.MAVLink_tandem_controller_status_message(
            s.time_usec, s.tick, 0, 2, 0, 0, result.solve_time_s, result.iterations,
            result.cost, result.max_slack, 0.1, 0, 0.001, s.payload_pos.tolist(), 11,
            pred[0].tolist(), pred[1].tolist(), pred[2].tolist()))  # fmt: skip

    def estimate():
        return paper_state(
            s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates, s.payload_pos, s.payload_vel
        )

    return {
        "decode": best_us(lambda: decode_sim_state(codec.decode(frame)), args.repeat),
        "estimator": best_us(estimate, args.repeat),
        "reference": best_us(
            lambda: reference_horizon(reference, t_s, mpc.horizon, dm.dt_s, dm.trim.x),
            args.repeat,
        ),
        "solve": result.solve_time_s * 1e6,  # the tick's own solve (hot start)
        "encode": best_us(encode, args.repeat),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20, help="calls per piece per tick")
    args = parser.parse_args()
    vehicle = load_vehicle()
    cfg = load_controller_config()
    dt_s = load_timing().control_period_s
    dm = discrete_model(vehicle, dt_s)
    lo, hi = vehicle.rotor_speed_min, vehicle.rotor_speed_max
    x0 = dm.trim.x.copy()
    x0[:6] = 0.0
    traj = Spiral(radius_m=1.0, period_s=20.0, climb_m_s=0.1, duration_s=30.0)
    log = fly(PaperModel(vehicle), MpcController(dm, cfg, lo, hi), x0, traj.sample, 30.0,
              dt_s, dm.trim.x, dm.trim.u)  # fmt: skip
    # the spiral as an uploaded mission: waypoints every 0.5 s with velocities
    wp_t = np.arange(0.0, 30.0 + 1e-9, 0.5)
    wp_p, wp_v = traj.sample(wp_t)
    mission = MissionReference(wp_t, wp_p, wp_v)
    reference = Shifted(mission, 0.0)  # the commander's source (flight/commander.py)

    sim_codec, fc_codec = Codec(*keys.SIMULATOR), Codec(*keys.FLIGHT_CONTROLLER)
    mpc = MpcController(dm, cfg, lo, hi)
    rows = []
    for k, x in enumerate(log.tick_states):
        u_prev = dm.trim.u if k == 0 else log.inputs[k - 1]
        t_s = k * dt_s
        qp, qv, qq, qr, pp, pv = rigid_body_state(x, vehicle.cable_length)
        state = SimStateArrays(int(round(t_s * 1e6)), k, qp, qv, qq, qr, pp, pv,
                               np.full(2, 1.2), np.ones(2, bool), u_prev, 1)  # fmt: skip
        frame = sim_codec.encode(encode_sim_state(state))
        s = decode_sim_state(fc_codec.decode(frame))
        x_ref = reference_horizon(reference, t_s, mpc.horizon, dt_s, dm.trim.x)
        result = mpc.solve(paper_state(s.quad_pos, s.quad_vel, s.quad_q, s.quad_rates,
                                       s.payload_pos, s.payload_vel), x_ref, u_prev)  # fmt: skip
        rows.append(time_pieces(frame, fc_codec, s, reference, t_s, mpc, dm, result, hi, args))
    med = {key: float(np.median([r[key] for r in rows])) for key in rows[0]}
    med["total"] = sum(med.values())
    cpu = cpu_model()
    print(
        f"{len(rows)} ticks; median per tick, us: "
        + ", ".join(f"{k} {v:.1f}" for k, v in med.items())
    )
    print(json.dumps({"median_us": {k: round(v, 1) for k, v in med.items()}, "ticks": len(rows),
                      "machine": cpu, "load": os.getloadavg(),
                      "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}))  # fmt: skip


if __name__ == "__main__":
    main()
