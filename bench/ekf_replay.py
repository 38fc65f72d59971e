"""The fc's sensor side per 5 Hz tick on a fixed recorded flight (issue 22's cost): what flying on
sensors adds to tandem-fc's CPU, and the estimates it gives, to compare two versions of the EKF.

The input: the nominal blended spiral flown by the default controller (5 Hz MPC, 100 Hz inner
loop) on the simulator's truth, in one process (sim.plant, sim.sensors: sim.toml's [sensors]),
every actuator step's rotor command, IMU samples (400 Hz, both quads) and motion-capture
frames (captured at 100 Hz, delivered their latency later). The controller flies on the truth,
so the input does not depend on the EKF: it is the same for every version of it.

The replay, timed (this thread's CPU, ``time.thread_time``): per actuator step the frames as
MAVLink 2 bytes -> messages.codec decode -> flight.navigation.SensorFeed (flight.run's, as
tandem-fc builds it: decode_imu / decode_mocap, flight.ekf.CableEkf), the step's
TANDEM_SENSOR_TICK, ``ready`` (the vehicle state the controllers fly on), the estimate's
messages encoded as the fc sends them, the rotor command. Not in it: Zenoh, signing and
verifying (messages/bus.py), the controllers (bench/fc_tick.py, bench/sil_rtf.py: the whole
process). Reported per 5 Hz tick (20 steps): median and p90 of the whole, and the medians of
``decode`` (codec only), ``ekf`` (CableEkf's own calls) and ``feed`` (the rest).

``--save FILE.npz`` keeps every step's posterior (z (52,), P (52, 52)); ``--compare FILE.npz``
prints how far this version's are from it (max over steps of |dz|_inf / |z|_inf, and of P's).

    python bench/ekf_replay.py [--duration 30] [--save a.npz] [--compare a.npz]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.machine import cpu_model  # noqa: E402
from common.timing import load_timing  # noqa: E402
from common.vehicle import load_vehicle  # noqa: E402
from flight.config import load_controller_config  # noqa: E402
from flight.estimator import state_of  # noqa: E402
from flight.laws import build_laws  # noqa: E402
from flight.linearize import discrete_model  # noqa: E402
from flight.run import build_inner_loop, build_sensor_feed, laws_config  # noqa: E402
from messages import keys  # noqa: E402
from messages import sensors as wire  # noqa: E402
from messages.codec import Codec  # noqa: E402
from messages.dialect import mavlink as mav  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402
from sim.sensors import SensorSuite  # noqa: E402
from tests.inprocess_loop import trajectory  # noqa: E402

STEP_US = 10_000  # the actuator period (timing.toml's 100 Hz)
TICK_STEPS = 20  # actuator periods per 5 Hz tick


@dataclasses.dataclass(frozen=True)
class Step:
    """One actuator step of the recorded flight: the command from ``time_us`` on, and the
    frames (bytes, in the order the simulator publishes them) up to ``time_us + STEP_US``."""

    time_us: int
    u: np.ndarray  # (8,) rad/s
    frames: list[bytes]  # HIGHRES_IMU..., TANDEM_MOCAP..., TANDEM_SENSOR_TICK


def record(duration_s: float) -> tuple[bytes, list[Step]]:
    """(the parked mocap frame, the steps) of the truth-fed spiral, frames encoded as the
    simulator's."""
    vehicle = load_vehicle()
    sim, cfg, timing = load_sim_config(), load_controller_config(), load_timing()
    dm = discrete_model(vehicle, timing.control_period_s)
    law = build_laws(dm, laws_config(cfg, timing), vehicle)["mpc"]  # as tandem-fc
    inner = build_inner_loop(dm, cfg, timing, vehicle)
    plant = Plant(vehicle, sim)
    suite = SensorSuite(sim.sensors, vehicle.gravity)
    codec = Codec(*keys.SIMULATOR)
    sample = trajectory("spiral", duration_s).sample
    parked = codec.encode(wire.encode_mocap(suite.parked(plant.state())))
    u = plant.trim_rotor_speeds.copy()
    steps = []
    for k in range(round(duration_s * 1e6 / STEP_US)):
        t_us = k * STEP_US
        x = state_of(plant.state())
        if k % TICK_STEPS == 0:
            mean = inner.applied_mean()
            u = law.control(x, sample, t_us * 1e-6, u if mean is None else mean).u
            inner.start_tick(x, u, law.disturbance())
        else:
            u = inner.command(x, k % TICK_STEPS)
        plant.set_rotor_speeds(u)
        div, samples, _ = plant.advance_recorded(STEP_US * 1e-6, sim.sensors.imu.rate_hz)
        if div is not None:
            raise RuntimeError(f"the recorded flight diverged: {div.reason} at {div.time_s} s")
        imu, mocap = suite.measure(samples, t_us + STEP_US)
        tick = wire.SensorTick(
            t_us + STEP_US, k + 1, mav.TANDEM_SIM_STATUS_RUNNING, len(imu), len(mocap)
        )
        msgs = [*wire.encode_imus(imu), *(wire.encode_mocap(f) for f in mocap)]
        frames = [codec.encode(m) for m in [*msgs, wire.encode_sensor_tick(tick)]]
        steps.append(Step(t_us, np.asarray(u, float).copy(), frames))
    return parked, steps


class _Timed:
    """``fn`` with this thread's CPU time added to ``self.s``."""

    def __init__(self, fn):
        self.fn, self.s = fn, 0.0

    def __call__(self, *args):
        t0 = time.thread_time()
        try:
            return self.fn(*args)
        finally:
            self.s += time.thread_time() - t0


def replay(parked: bytes, steps: list[Step]) -> tuple[dict, np.ndarray, np.ndarray]:
    """(CPU ms per 5 Hz tick: lists ``total``, ``decode``, ``ekf``; every step's z (n, 52)
    and P (n, 52, 52)) of the fc's sensor side on the recorded frames."""
    vehicle = load_vehicle()
    cfg = load_controller_config()
    timing = dataclasses.replace(load_timing(), sensors="simulated", mode="lockstep")
    dm = discrete_model(vehicle, timing.control_period_s)
    feed = build_sensor_feed(dm, cfg, timing, vehicle)
    assert feed is not None
    ekf = feed.ekf
    timed = {name: _Timed(getattr(ekf, name)) for name in ("add_imu", "add_mocap", "advance_to")}
    for name, fn in timed.items():
        setattr(ekf, name, fn)
    rx, tx = Codec(*keys.FLIGHT_CONTROLLER), Codec(*keys.FLIGHT_CONTROLLER)
    feed.on_sensor(rx.decode(parked))
    zs, Ps, per_tick = [], [], {"total": [], "decode": [], "ekf": []}
    total = decode = 0.0
    for k, step in enumerate(steps):
        t0 = time.thread_time()
        feed.command(step.time_us, step.u)
        for frame in step.frames:
            d0 = time.thread_time()
            msg = rx.decode(frame)
            decode += time.thread_time() - d0
            if msg.get_type() == "TANDEM_SENSOR_TICK":
                feed.on_tick(msg, 0.0)
            else:
                feed.on_sensor(msg)
        (ready,) = feed.ready(0.0)
        for out in feed.estimate_messages():
            tx.encode(out)
        total += time.thread_time() - t0
        assert np.all(np.isfinite(ready[1])), f"no estimate at step {k}"
        last = ekf._steps[-1]
        zs.append(last.z.copy())
        Ps.append(last.P.copy())
        if (k + 1) % TICK_STEPS == 0:
            spent = sum(t.s for t in timed.values())
            for key, value in (("total", total), ("decode", decode), ("ekf", spent)):
                per_tick[key].append(value * 1e3)
            total = decode = 0.0
            for t in timed.values():
                t.s = 0.0
    return per_tick, np.array(zs), np.array(Ps)


def distance(z, P, ref_path: str) -> dict:
    """How far (z, P) are from the saved ones: max over steps of the inf-norm ratios."""
    ref = np.load(ref_path)
    z0, P0 = ref["z"], ref["P"]
    if z0.shape != z.shape:
        raise SystemExit(f"{ref_path}: {z0.shape[0]} steps saved, {z.shape[0]} replayed")
    dz = np.max(np.abs(z - z0), axis=1) / np.max(np.abs(z0), axis=1)
    dP = np.max(np.abs(P - P0), axis=(1, 2)) / np.max(np.abs(P0), axis=(1, 2))
    diag = np.abs(np.diagonal(P, axis1=1, axis2=2) / np.diagonal(P0, axis1=1, axis2=2) - 1.0)
    return {
        "z_rel_max": float(dz.max()),
        "P_rel_max": float(dP.max()),
        "P_diag_rel_max": float(diag.max()),
        "x_abs_max": float(np.max(np.abs(z[:, :26] - z0[:, :26]))),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="s of flight")
    p.add_argument("--save", help="write every step's posterior (z, P) to this .npz")
    p.add_argument("--compare", help="compare the posteriors with this --save file")
    args = p.parse_args()
    parked, steps = record(args.duration)
    per_tick, z, P = replay(parked, steps)
    total = np.array(per_tick["total"][1:])  # the first tick compiles nothing but warms caches
    med = {key: round(float(np.median(v[1:])), 3) for key, v in per_tick.items()}
    med["feed"] = round(med["total"] - med["decode"] - med["ekf"], 3)
    out = {
        "per_tick_ms": {"p50": med["total"], "p90": round(float(np.percentile(total, 90)), 3)},
        "median_ms": med,
        "ticks": len(total),
        "frames_per_tick": round(sum(len(s.frames) for s in steps) / (len(steps) / TICK_STEPS)),
    }
    print(
        f"{out['ticks']} ticks, {out['frames_per_tick']} frames per tick; sensor side per 5 Hz "
        f"tick: p50 {med['total']:.2f} ms (decode {med['decode']:.2f}, ekf {med['ekf']:.2f}, "
        f"feed {med['feed']:.2f}), p90 {out['per_tick_ms']['p90']:.2f} ms",
        flush=True,
    )
    if args.save:
        np.savez(args.save, z=z, P=P)
    if args.compare:
        out["against"] = {"file": args.compare, **distance(z, P, args.compare)}
        print(f"against {args.compare}: {out['against']}", flush=True)
    out.update(
        machine=cpu_model(),
        load=os.getloadavg(),
        date_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
