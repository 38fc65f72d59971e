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
