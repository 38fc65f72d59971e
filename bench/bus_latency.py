"""Bus latency and throughput between two processes on loopback (not a test).

``python bench/bus_latency.py [--n 2000] [--burst 20000]``: the parent (sim identity)
publishes TANDEM_SIM_STATE; a child process (flight-controller identity) answers
each with HIL_ACTUATOR_CONTROLS, as in lockstep. Reports one-way latency (publish ->
subscriber callback in the other process, CLOCK_MONOTONIC is shared by processes),
round trip (publish -> answer received) p50/p99, and a burst's messages per second.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time

import numpy as np

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import free_local_endpoint, load_bus_config
from messages.dialect import mavlink

BURST_TICK = 1 << 30  # ticks at or above this are counted, not answered


def state(stamp_ns: int, tick: int) -> mavlink.MAVLink_tandem_sim_state_message:
    # time_usec carries the monotonic publish time in ns here (bench only).
    return mavlink.MAVLink_tandem_sim_state_message(
        stamp_ns, tick, [0.5, 0, 1, -0.5, 0, 1], [0.0] * 6, [1, 0, 0, 0] * 2, [0.0] * 6,
        [0, 0, 0.3], [0.0] * 3, [1.4, 1.4], 3, 1, [449.0] * 8,
    )  # fmt: skip


def bus_config(listen: str, connect: str, express: bool):
    cfg = load_bus_config(env={}).with_endpoints(listen=(listen,), connect=(connect,))
    return dataclasses.replace(cfg, express=express)


def echo(listen: str, connect: str, express: bool) -> None:
    """Child: answer each state, record one-way latencies and the burst's arrival times."""
    cfg = bus_config(listen, connect, express)
    one_way, burst = [], []
    with Bus(cfg, Codec(*keys.FLIGHT_CONTROLLER)) as bus:
        states = bus.queue(["TANDEM_SIM_STATE", "STATUSTEXT"], sender=keys.SIMULATOR, maxsize=10**6)
        controls = [0.64] * 8 + [0.0] * 8
        ended = False
        while (item := states.get(timeout=1.0 if ended else 60.0)) is not None:
            msg = item[0]
            now = time.monotonic_ns()
            if msg.get_type() == "STATUSTEXT":
                ended = True  # frames on other keys may still be in the queue: drain it
                continue
            if msg.tick >= BURST_TICK:
                burst.append(now)
                continue
            one_way.append(now - msg.time_usec)
            bus.publish(
                mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, controls, 0, 1)
            )
    rate = (len(burst) - 1) / ((burst[-1] - burst[0]) * 1e-9) if len(burst) > 1 else 0.0
    print(json.dumps({"one_way_ns": one_way, "burst_received": len(burst), "burst_rate": rate}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="round trips")
    parser.add_argument("--burst", type=int, default=20000, help="frames in the burst")
    parser.add_argument("--no-express", action="store_true", help="let Zenoh batch frames")
    args = parser.parse_args()
    own, peer = free_local_endpoint(), free_local_endpoint()
    cfg = bus_config(own, peer, not args.no_express)
    cmd = [sys.executable, __file__, "--echo", peer, own, str(int(cfg.express))]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    with Bus(cfg, Codec(*keys.SIMULATOR)) as bus:
        answers = bus.queue(["HIL_ACTUATOR_CONTROLS"], sender=keys.FLIGHT_CONTROLLER)
        while True:  # until the child is connected and subscribed
            bus.publish(state(time.monotonic_ns(), 0))
            if answers.get(timeout=0.2) is not None:
                break
        while answers.get(timeout=0.5) is not None:
            pass
        rtt = []
        for i in range(args.n):
            t0 = time.monotonic_ns()
            bus.publish(state(t0, i + 1))
            while (item := answers.get(timeout=5.0)) is not None and item[0].time_usec != t0:
                pass
            rtt.append(time.monotonic_ns() - t0)
        t0 = time.perf_counter()
        for i in range(args.burst):
            bus.publish(state(0, BURST_TICK + i))
        send_rate = args.burst / (time.perf_counter() - t0)
        bus.publish(mavlink.MAVLink_statustext_message(6, b"end", 0, 0))
        out, _ = child.communicate(timeout=120)
    res = json.loads(out)
    one_way = np.array(res["one_way_ns"][-args.n :]) * 1e-3
    rtt_us = np.array(rtt) * 1e-3
    print(f"frames: TANDEM_SIM_STATE {len(bus.codec.encode(state(0, 0)))} B, express={cfg.express}")
    for name, v in (("one-way publish->callback", one_way), ("round trip", rtt_us)):
        p50, p99 = np.percentile(v, [50, 99])
        print(
            f"{name:26s} p50 {p50:7.0f} us  p99 {p99:7.0f} us  max {v.max():7.0f} us  (n={v.size})"
        )
    print(f"burst: published {send_rate:8.0f} msg/s; received {res['burst_rate']:8.0f} msg/s "
          f"({res['burst_received']}/{args.burst} frames)")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--echo":
        echo(sys.argv[2], sys.argv[3], bool(int(sys.argv[4])))
    else:
        main()
