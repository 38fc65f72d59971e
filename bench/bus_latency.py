"""Bus latency and throughput between two processes on loopback (not a test).

``python bench/bus_latency.py [--n 2000] [--burst 20000] [--modes off,signed,tls]``: the
parent (sim identity) publishes TANDEM_SIM_STATE; a child process (flight-controller
identity) answers each with HIL_ACTUATOR_CONTROLS, as in lockstep. Reports one-way
latency (publish -> subscriber callback in the other process, CLOCK_MONOTONIC is shared
by processes), round trip (publish -> answer received) p50/p99, and a burst's messages
per second, for each security mode in the same run, one after the other: ``off`` (no
signing), ``signed`` (MAVLink 2 signing, replay windows, roles; Zenoh over TCP) and
``tls`` (signed, and Zenoh links mutual TLS with access control: the shipped default).
Each mode has its own temporary config dir and key ring.

``--readers callback,inbox``: how each side takes its frames, each reader in turn per mode:
``callback`` (``Bus.queue``: zenoh-python's callback thread decodes and queues, the main
thread takes) or ``inbox`` (the lockstep exchange's: frames addressed to the node, read from
a Zenoh FIFO by the main thread itself, ``messages.inbox.NodeInbox``). Also the parent's CPU
per round trip (every thread of the process).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import queue
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, free_local_endpoint, load_bus_config
from messages.dialect import mavlink
from messages.inbox import NodeInbox

BURST_TICK = 1 << 30  # ticks at or above this are counted, not answered
ROOT = Path(__file__).resolve().parent.parent
MODES = {"off": ("false", "false"), "signed": ("true", "false"), "tls": ("true", "true")}


def state(stamp_ns: int, tick: int) -> mavlink.MAVLink_tandem_sim_state_message:
    # time_usec carries the monotonic publish time in ns here (bench only).
    return mavlink.MAVLink_tandem_sim_state_message(
        stamp_ns, tick, [0.5, 0, 1, -0.5, 0, 1], [0.0] * 6, [1, 0, 0, 0] * 2, [0.0] * 6,
        [0, 0, 0.3], [0.0] * 3, [1.4, 1.4], 3, 1, [449.0] * 8,
    )  # fmt: skip


def mode_config_dir(directory: Path, mode: str) -> Path:
    """A config dir holding bus.toml with the security settings of ``mode`` and its ring."""
    enabled, tls = MODES[mode]
    text = (ROOT / "config" / "bus.toml").read_text()
    text = re.sub(r"(?m)^enabled = (true|false)", f"enabled = {enabled}", text)
    text = re.sub(r"(?m)^zenoh_tls = (true|false)", f"zenoh_tls = {tls}", text)
    (directory / "bus.toml").write_text(text)
    ensure_local_keyring(directory, env={})
    return directory


def bus_config(cfg_dir: str, listen: str, connect: str, express: bool):
    cfg = load_bus_config(cfg_dir, env={}).with_endpoints(listen=(listen,), connect=(connect,))
    # the echo answers as the fc flying on the truth: the readers table gives it the state
    return dataclasses.replace(cfg.with_reader("flight"), express=express)


class Reader:
    """``get(timeout)`` -> message or None, and where to answer (``to``), for one reader kind."""

    def __init__(self, bus: Bus, names: list[str], sender, reader: str) -> None:
        self.to = sender if reader == "inbox" else None
        if reader == "inbox":
            self._inbox = NodeInbox(bus.addressed_frames(names, sender))
            self._queue = None
        else:
            self._queue = bus.queue(names, sender=sender, maxsize=10**6)

    def get(self, timeout: float):
        if self._queue is not None:
            item = self._queue.get(timeout=timeout)
            return None if item is None else item[0]
        try:
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None


def echo(cfg_dir: str, listen: str, connect: str, express: bool, reader: str) -> None:
    """Child: answer each state, record one-way latencies and the burst's arrival times."""
    cfg = bus_config(cfg_dir, listen, connect, express)
    one_way, burst = [], []
    with Bus(cfg, Codec(*keys.FLIGHT_CONTROLLER)) as bus:
        states = Reader(bus, ["TANDEM_SIM_STATE", "STATUSTEXT"], keys.SIMULATOR, reader)
        controls = [0.64] * 8 + [0.0] * 8
        ended = False
        while (msg := states.get(timeout=1.0 if ended else 60.0)) is not None:
            now = time.monotonic_ns()
            if msg.get_type() == "STATUSTEXT":
                ended = True  # frames on other keys may still be in the queue: drain it
                continue
            if msg.tick >= BURST_TICK:
                burst.append(now)
                continue
            one_way.append(now - msg.time_usec)
            bus.publish(
                mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, controls, 0, 1),
                to=states.to,
            )
    rate = (len(burst) - 1) / ((burst[-1] - burst[0]) * 1e-9) if len(burst) > 1 else 0.0
    print(json.dumps({"one_way_ns": one_way, "burst_received": len(burst), "burst_rate": rate}))


def run_mode(cfg_dir: Path, n: int, burst: int, express: bool, reader: str) -> dict:
    """One parent/child exchange with the config of ``cfg_dir``; latencies in us."""
    own, peer = free_local_endpoint(), free_local_endpoint()
    cfg = bus_config(str(cfg_dir), own, peer, express)
    cmd = [sys.executable, __file__, "--echo", str(cfg_dir), peer, own, str(int(express)), reader]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    with Bus(cfg, Codec(*keys.SIMULATOR)) as bus:
        answers = Reader(bus, ["HIL_ACTUATOR_CONTROLS"], keys.FLIGHT_CONTROLLER, reader)
        while True:  # until the child is connected and subscribed
            bus.publish(state(time.monotonic_ns(), 0), to=answers.to)
            if answers.get(timeout=0.2) is not None:
                break
        while answers.get(timeout=0.5) is not None:
            pass
        rtt = []
        cpu0 = time.process_time()
        for i in range(n):
            t0 = time.monotonic_ns()
            bus.publish(state(t0, i + 1), to=answers.to)
            while (msg := answers.get(timeout=5.0)) is not None and msg.time_usec != t0:
                pass
            rtt.append(time.monotonic_ns() - t0)
        cpu_us = (time.process_time() - cpu0) / n * 1e6
        t0 = time.perf_counter()
        for i in range(burst):
            bus.publish(state(0, BURST_TICK + i), to=answers.to)
        send_rate = burst / (time.perf_counter() - t0)
        bus.publish(mavlink.MAVLink_statustext_message(6, b"end", 0, 0), to=answers.to)
        out, _ = child.communicate(timeout=120)
        frame_len = len(bus.codec.encode(state(0, 0))) + (13 if cfg.security.enabled else 0)
        drops = bus.drops
    res = json.loads(out)
    return {
        "one_way_us": np.array(res["one_way_ns"][-n:]) * 1e-3,
        "rtt_us": np.array(rtt) * 1e-3,
        "cpu_us_per_round_trip": cpu_us,
        "send_rate": send_rate,
        "recv_rate": res["burst_rate"],
        "burst_received": res["burst_received"],
        "frame_len": frame_len,
        "drops": drops,
    }


def cpu_cost_us(repeats: int = 20000) -> dict[str, float]:
    """CPU per TANDEM_SIM_STATE frame (process time, us): encode, sign, decode, verify.

    Verify = signature + replay window + role table, as the bus does (messages.bus._Security).
    Load-independent, unlike the latencies: it is the security's own cost per frame."""
    from messages.codec import Codec as _Codec
    from messages.config import role_table
    from messages.signing import (
        ReplayWindows,
        now_timestamp,
        sign_frame,
        signature_fields,
        signature_matches,
    )

    codec, msg = _Codec(*keys.SIMULATOR), state(0, 1)
    secret_key = bytes(range(32))
    roles = role_table(load_bus_config(env={}, verify_keyring=False).security)
    windows = ReplayWindows(None, 60.0)
    frame = codec.encode(msg)
    base = now_timestamp()
    signed = [sign_frame(frame, secret_key, 0, base + i) for i in range(repeats)]

    def clock(fn) -> float:
        t0 = time.process_time()
        for i in range(repeats):
            fn(i)
        return (time.process_time() - t0) / repeats * 1e6

    def verify(i):
        f = signed[i]
        decoded = codec.decode(f)
        assert signature_matches(f, secret_key)
        link, ts = signature_fields(f)
        assert windows.check((1, 25, link, decoded.get_msgId()), ts, f[-6:]) is None
        assert roles.allowed(keys.SIMULATOR, decoded)

    return {
        "encode": clock(lambda i: codec.encode(msg)),
        "sign": clock(lambda i: sign_frame(frame, secret_key, 0, i)),
        "decode": clock(lambda i: codec.decode(frame)),
        "decode + verify": clock(verify),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="round trips")
    parser.add_argument("--burst", type=int, default=20000, help="frames in the burst")
    parser.add_argument("--no-express", action="store_true", help="let Zenoh batch frames")
    parser.add_argument("--modes", default="off,signed,tls", help="security modes, in order")
    parser.add_argument(
        "--readers", default="callback,inbox", help="how frames are taken: callback, inbox"
    )
    args = parser.parse_args()
    modes = args.modes.split(",")
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        parser.error(f"--modes: unknown {unknown} (known: {', '.join(MODES)})")
    express = not args.no_express
    cost = cpu_cost_us()
    print("CPU per frame (us): " + ", ".join(f"{k} {v:.1f}" for k, v in cost.items()))
    print(f"express={express}, {args.n} round trips, burst {args.burst} frames")
    readers = args.readers.split(",")
    if set(readers) - {"callback", "inbox"}:
        parser.error(f"--readers: callback or inbox, not {args.readers}")
    for mode, reader in ((m, r) for m in modes for r in readers):
        with tempfile.TemporaryDirectory() as tmp:
            r = run_mode(mode_config_dir(Path(tmp), mode), args.n, args.burst, express, reader)
        print(
            f"[{mode}, {reader}] TANDEM_SIM_STATE frame {r['frame_len']} B, drops "
            f"{r['drops'] or 0}; parent CPU {r['cpu_us_per_round_trip']:.0f} us per round trip"
        )
        for name, v in (
            ("one-way publish->callback", r["one_way_us"]),
            ("round trip", r["rtt_us"]),
        ):
            p50, p99 = np.percentile(v, [50, 99])
            print(
                f"  {name:26s} p50 {p50:7.0f} us  p99 {p99:7.0f} us  max {v.max():7.0f} us"
                f"  (n={v.size})"
            )
        print(f"  burst: published {r['send_rate']:8.0f} msg/s; received {r['recv_rate']:8.0f} "
              f"msg/s ({r['burst_received']}/{args.burst} frames)")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) == 7 and sys.argv[1] == "--echo":
        echo(sys.argv[2], sys.argv[3], sys.argv[4], bool(int(sys.argv[5])), sys.argv[6])
    else:
        main()
