"""The Python pieces of one lockstep exchange, each timed alone in one process (not a test).

One exchange: the simulator takes a rotor command, integrates one actuator period and sends
its state; the fc takes the state and answers with the inner loop's command. Each piece runs
``--n`` times on the stack's own data (the default vehicle at trim, the default inner loop),
process CPU per call in microseconds; the best of ``--repeat`` rounds, so preemption by other
processes drops out. Hot caches and no thread hand-over: a floor under what the pieces cost in
the running stack (bench/exchange_profile.py measures that, per process and thread, with the
transport and the wake-ups).

    python bench/exchange_pieces.py [--n 3000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import cpu_model  # noqa: E402
from common.timing import load_timing  # noqa: E402
from common.vehicle import load_vehicle  # noqa: E402
from flight.config import load_controller_config  # noqa: E402
from flight.estimator import state_of  # noqa: E402
from flight.linearize import discrete_model  # noqa: E402
from flight.run import build_inner_loop  # noqa: E402
from messages import keys  # noqa: E402
from messages.codec import Codec  # noqa: E402
from messages.dialect import mavlink as mav  # noqa: E402
from messages.signing import now_timestamp, sign_frame, signature_matches  # noqa: E402
from messages.state import decode_sim_state, encode_bodies  # noqa: E402
from sim.commands import accept_command  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402

KEY = bytes(range(32))  # a signing key (any 32 bytes: the cost does not depend on it)


def clock(fn: Callable[[], object], n: int, repeat: int) -> float:
    """Best-of-``repeat`` process CPU per call of ``fn``, us."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, (time.process_time() - t0) / n)
    return best * 1e6


def pieces() -> dict[str, dict[str, Callable[[], object]]]:
    """The calls of one exchange by process, in the order they run, on trim data."""
    vehicle = load_vehicle()
    plant = Plant(vehicle, load_sim_config())
    plant.compile_kernels()
    omega = plant.trim_rotor_speeds.copy()
    sim_codec, fc_codec = Codec(*keys.SIMULATOR), Codec(*keys.FLIGHT_CONTROLLER)
    controls = np.zeros(16)
    controls[:8] = omega / vehicle.rotor_speed_max
    command = mav.MAVLink_hil_actuator_controls_message(0, controls.tolist(), 129, 1)
    command_frame = sign_frame(fc_codec.encode(command), KEY, 0, now_timestamp())
    state = plant.published_state()
    msg = encode_bodies(state, round(state.time_s * 1e6), 1, mav.TANDEM_SIM_STATUS_RUNNING)
    frame = sim_codec.encode(msg)
    signed = sign_frame(frame, KEY, 0, now_timestamp())
    decoded = fc_codec.decode(signed)
    arrays = decode_sim_state(decoded)
    timing = load_timing()
    dm = discrete_model(vehicle, timing.control_period_s)
    inner = build_inner_loop(dm, load_controller_config(), timing, vehicle)
    x = state_of(arrays)
    inner.start_tick(x, dm.trim.u)
    command_frame_fc = fc_codec.encode(command)

    def advance():
        plant.set_rotor_speeds(omega)
        plant.advance_sampled(0.01, 0.02)

    def build_command():
        c = np.zeros(16)
        c[:8] = np.asarray(omega, dtype=float) / vehicle.rotor_speed_max
        return mav.MAVLink_hil_actuator_controls_message(0, c.tolist(), 129, 1)

    return {
        "sim": {
            "decode command": lambda: sim_codec.decode(command_frame),
            "signature check": lambda: signature_matches(command_frame, KEY),
            "accept_command": lambda: accept_command(
                mav.TANDEM_SIM_STATUS_RUNNING, controls, 129, vehicle.rotor_speed_max
            ),
            "plant: set + advance 10 ms": advance,
            "plant.published_state": plant.published_state,
            "encode_bodies": lambda: encode_bodies(
                state, round(state.time_s * 1e6), 1, mav.TANDEM_SIM_STATUS_RUNNING
            ),
            "codec.encode": lambda: sim_codec.encode(msg),
            "sign_frame": lambda: sign_frame(frame, KEY, 0, 1),
        },
        "fc": {
            "decode state": lambda: fc_codec.decode(signed),
            "signature check": lambda: signature_matches(signed, KEY),
            "decode_sim_state": lambda: decode_sim_state(decoded),
            "state_of (26-state)": lambda: state_of(arrays),
            "inner loop command (gust's)": lambda: inner.command(x, 1),
            "command message": build_command,
            "codec.encode": lambda: fc_codec.encode(command),
            "sign_frame": lambda: sign_frame(command_frame_fc, KEY, 0, 1),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="calls per round")
    parser.add_argument("--repeat", type=int, default=5, help="rounds (the best is kept)")
    args = parser.parse_args()
    out: dict[str, dict[str, float]] = {}
    for process, calls in pieces().items():
        out[process] = {
            name: round(clock(fn, args.n, args.repeat), 2) for name, fn in calls.items()
        }
        print(f"{process}: {sum(out[process].values()):.1f} us per exchange")
        for name, us in out[process].items():
            print(f"  {name:32s} {us:7.2f} us")
    print(
        json.dumps(
            {
                "us_per_call": out,
                "us_per_exchange": {p: round(sum(v.values()), 1) for p, v in out.items()},
                "machine": cpu_model(),
                "load": os.getloadavg(),
                "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            }
        )
    )


if __name__ == "__main__":
    main()
