"""A bus closes promptly while its connect to a peer hangs in the handshake.

The case CI met (tandem-sim > 10 s to stop after SIGTERM): a peer's port accepted by the kernel
while its process was exiting, so the TLS handshake got no answer and Zenoh's session close
waited for that connect (its default handshake timeout is 10 s). Here the peer is a real socket
that accepts and never answers; the bus is a real Zenoh session with the stack's TLS.
"""

from __future__ import annotations

import shutil
import socket
import threading
import time

from common.config import default_config_dir
from messages import keys
from messages.bus import OPEN_TIMEOUT_MS, Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, free_local_endpoint, load_bus_config
from messages.dialect import mavlink

ZENOH_DEFAULT_OPEN_TIMEOUT_S = 10.0


def test_close_does_not_wait_for_a_connect_that_gets_no_answer(tmp_path):
    shutil.copy(default_config_dir() / "bus.toml", tmp_path / "bus.toml")
    ensure_local_keyring(tmp_path, env={})
    silent = socket.create_server(("127.0.0.1", 0))
    accepted: list[socket.socket] = []

    def accept_and_say_nothing():
        while True:
            try:
                accepted.append(silent.accept()[0])
            except OSError:  # closed at the end of the test
                return

    threading.Thread(target=accept_and_say_nothing, daemon=True).start()
    try:
        cfg = load_bus_config(tmp_path, node="simulator", env={}).with_endpoints(
            listen=(free_local_endpoint(),),
            connect=(f"tcp/127.0.0.1:{silent.getsockname()[1]}",),
        )
        bus = Bus(cfg, Codec(*keys.SIMULATOR))
        bus.publish(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        deadline = time.monotonic() + 5.0
        while not accepted and time.monotonic() < deadline:
            time.sleep(0.02)
        assert accepted, "the bus never tried to connect to the silent peer"
        started = time.monotonic()
        bus.close()
        took_s = time.monotonic() - started
    finally:
        silent.close()
        for conn in accepted:
            conn.close()
    # Zenoh's default would hold the close up to 10 s; ours gives a handshake 2 s (+ linger)
    assert took_s < min(ZENOH_DEFAULT_OPEN_TIMEOUT_S, 2 * OPEN_TIMEOUT_MS / 1000 + 1.0)


def test_a_bus_lingers_at_its_close_only_where_a_link_may_queue(tmp_path):
    """Between peers (the low-latency transport: a put writes its frame within the call) a
    bus closes at once; with a router among its links (compose: tandem-router, on Zenoh's
    default transport, which queues) it lingers ``close_linger`` first. A real tandem-router
    process, real sessions with the stack's TLS."""
    import subprocess
    import sys
    from pathlib import Path

    shutil.copy(default_config_dir() / "bus.toml", tmp_path / "bus.toml")
    ensure_local_keyring(tmp_path, env={})
    router_ep, peer_ep = free_local_endpoint(), free_local_endpoint()
    router = subprocess.Popen(
        [str(Path(sys.executable).parent / "tandem-router"), "--config", str(tmp_path),
         "--listen", router_ep],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    base = load_bus_config(tmp_path, node="simulator", env={})
    try:
        peer = Bus(base.with_endpoints(listen=(peer_ep,), connect=()), Codec(*keys.RECORDER))
        alone = Bus(
            base.with_endpoints(listen=(free_local_endpoint(),), connect=(peer_ep,)),
            Codec(*keys.SIMULATOR),
        )
        routed = Bus(
            base.with_endpoints(listen=(free_local_endpoint(),), connect=(router_ep,)),
            Codec(*keys.FLIGHT_CONTROLLER),
        )
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not routed.links_may_queue():
            time.sleep(0.05)
        assert routed.links_may_queue(), router.stdout.read() if router.poll() else "no router"
        assert alone.wait_for_peers(1, 10.0) and not alone.links_may_queue()
        for bus in (alone, routed):
            bus.publish(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        started = time.monotonic()
        routed.close()
        assert time.monotonic() - started >= routed.config.close_linger  # it waited
        alone.close()
        peer.close()
    finally:
        router.terminate()
        router.wait(timeout=10)
