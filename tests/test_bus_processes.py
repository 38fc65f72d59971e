"""Two real processes over Zenoh on loopback: no loss and order kept; injected drops counted.

Run as a script, this file is the sending peer (``python test_bus_processes.py send ...``).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import free_local_endpoint, load_bus_config
from messages.dialect import mavlink

ROOT = Path(__file__).resolve().parent.parent
N_FRAMES = 5000
RECEIVER = keys.RECORDER
TIMEOUT_S = 60.0


def sim_state(tick: int) -> mavlink.MAVLink_tandem_sim_state_message:
    return mavlink.MAVLink_tandem_sim_state_message(
        time_usec=tick * 1000, tick=tick, quad_pos=[0.5, 0, 1, -0.5, 0, 1], quad_vel=[0.0] * 6,
        quad_q=[1, 0, 0, 0] * 2, quad_rates=[0.0] * 6, payload_pos=[0, 0, 0.3],
        payload_vel=[0.0] * 3, cable_tension=[1.4, 1.4], cable_taut=3,
        sim_status=mavlink.TANDEM_SIM_STATUS_RUNNING, rotor_speed=[449.0] * 8,
    )  # fmt: skip


def send(cfg_dir: str, listen: str, connect: str, n: int, drop_fraction: float, seed: int) -> None:
    """The sending peer: wait for the receiver's heartbeat, send n states, then a STATUSTEXT."""
    cfg = load_bus_config(cfg_dir, env={}).with_endpoints(listen=(listen,), connect=(connect,))
    cfg = cfg.with_faults(drop_fraction, seed, drop_names=("TANDEM_SIM_STATE",))
    with Bus(cfg, Codec(*keys.SIMULATOR)) as bus:
        hello = bus.queue(["HEARTBEAT"], sender=RECEIVER)
        if hello.get(timeout=TIMEOUT_S) is None:
            sys.exit("no heartbeat from the receiver")
        sent = sum(bus.publish(sim_state(i)) for i in range(n))
        bus.publish(mavlink.MAVLink_statustext_message(6, f"done {sent}".encode(), 0, 0))
        acks = bus.queue(["STATUSTEXT"], sender=RECEIVER)  # the receiver's "got it"
        injected = sum(d.get("injected", 0) for d in bus.drops.values())
        print(f"sent {sent} injected {injected}", flush=True)
        if acks.get(timeout=TIMEOUT_S) is None:  # the receiver has everything: safe to close
            sys.exit("no acknowledgement from the receiver")


def exchange(tmp_path, drop_fraction: float, seed: int = 1) -> tuple[list[int], list[int], int]:
    """Run a sender process; return (ticks received, seqs received, injected drops reported)."""
    from tests.sil import make_config_dir  # not at import: this file is also the sender script

    own, peer = free_local_endpoint(), free_local_endpoint()
    cfg_dir = make_config_dir(tmp_path)  # its own key ring: signed frames when security is on
    cfg = load_bus_config(cfg_dir, env={}).with_endpoints(listen=(own,), connect=(peer,))
    child = None
    with Bus(cfg, Codec(*RECEIVER)) as bus:
        states = bus.queue(["TANDEM_SIM_STATE"], sender=keys.SIMULATOR, maxsize=N_FRAMES + 10)
        done = bus.queue(["STATUSTEXT"], sender=keys.SIMULATOR)
        stop = threading.Event()

        def beat():
            while not stop.wait(0.05):
                bus.publish(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))  # not a GCS one

        beater = threading.Thread(target=beat, daemon=True)
        beater.start()
        args = [__file__, "send", str(cfg_dir), peer, own, str(N_FRAMES), str(drop_fraction)]
        args.append(str(seed))
        child = subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, text=True)
        try:
            if done.get(timeout=TIMEOUT_S) is None:
                child.kill()
                raise AssertionError(
                    f"sender never finished: peers {bus.peer_count()}, {len(states)} states, "
                    f"drops {bus.drops}, sender said {child.communicate()[0]!r}"
                )
            stop.set()
            ack = mavlink.MAVLink_statustext_message(6, b"got it", 0, 0)
            while child.poll() is None:  # until the sender has closed its bus
                bus.publish(ack)
                time.sleep(0.05)
            out, _ = child.communicate(timeout=TIMEOUT_S)
        finally:
            stop.set()
            if child.poll() is None:
                child.kill()
        beater.join()
        assert child.returncode == 0, out
        sent, injected = (int(w) for w in out.split()[1::2])
        assert sent + injected == N_FRAMES
        ticks, seqs = [], []
        while len(ticks) < sent and (item := states.get(timeout=10.0)) is not None:
            ticks.append(item[0].tick)
            seqs.append(item[0].get_seq())
        assert states.get(timeout=0.1) is None  # nothing beyond what was sent
        assert bus.drops == {}, bus.drops  # nothing undecodable arrived
    return ticks, seqs, injected


@pytest.mark.slow
def test_5000_frames_arrive_all_and_in_order(tmp_path):
    ticks, seqs, injected = exchange(tmp_path, 0.0)
    assert injected == 0
    assert ticks == list(range(N_FRAMES))
    assert seqs == [i % 256 for i in range(N_FRAMES)]  # sender's per-frame sequence, unbroken


@pytest.mark.slow
def test_injected_drop_of_20_percent_is_seen_by_the_receiver(tmp_path):
    ticks, seqs, injected = exchange(tmp_path, 0.2, seed=5)
    missing = N_FRAMES - len(ticks)
    assert missing == injected  # every loss is an injected one: the transport lost nothing
    assert 0.17 <= missing / N_FRAMES <= 0.23
    assert ticks == sorted(set(ticks))  # order kept, no duplicates
    # Sequence numbers are assigned before the drop, so the gaps show as they would on a link.
    gaps = sum((b - a) % 256 - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert gaps == (ticks[-1] - ticks[0] + 1) - len(ticks)


if __name__ == "__main__":
    _, mode, cfg_dir, listen_ep, connect_ep, n, fraction, seed = sys.argv
    assert mode == "send"
    send(cfg_dir, listen_ep, connect_ep, int(n), float(fraction), int(seed))
