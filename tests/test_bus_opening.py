"""A node's bus opened beside its build (messages.opening.BusOpening), on real Zenoh sessions
with the stack's TLS: the open's own wait runs beside the caller's work, the bus works, it is
closed when the block ends (also when the build failed), and an open that fails says why in
the caller's thread."""

from __future__ import annotations

import shutil
import time

import pytest

from common.config import default_config_dir
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, free_local_endpoint, load_bus_config
from messages.dialect import mavlink
from messages.opening import BusOpening


@pytest.fixture
def config_dir(tmp_path):
    shutil.copy(default_config_dir() / "bus.toml", tmp_path / "bus.toml")
    ensure_local_keyring(tmp_path, env={})
    return tmp_path


def node_config(config_dir, node: str, listen: str, connect: tuple[str, ...]):
    return load_bus_config(config_dir, node=node, env={}).with_endpoints(
        listen=(listen,), connect=connect
    )


def test_the_open_waits_beside_the_build_and_the_bus_carries_frames(config_dir):
    sim_at, fc_at, absent = (free_local_endpoint() for _ in range(3))
    heard = []
    with Bus(node_config(config_dir, "simulator", sim_at, ()), Codec(*keys.SIMULATOR)) as sim:
        sim.subscribe(["HEARTBEAT"], lambda msg, key: heard.append(key))
        started = time.monotonic()
        # a peer that is not up: Zenoh's open waits its scouting delay (0.5 s) for it
        fc_cfg = node_config(config_dir, "flight", fc_at, (sim_at, absent))
        with BusOpening(fc_cfg, Codec(*keys.FLIGHT_CONTROLLER)) as opening:
            build_done_s = time.monotonic() - started  # (the caller's build would run here)
            fc = opening.result()
            opened_s = time.monotonic() - started
            deadline = time.monotonic() + 5.0
            while not heard and time.monotonic() < deadline:
                fc.publish(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
                time.sleep(0.05)
        assert heard, "the opened bus carried no frame"
        # the caller was free while the open waited (Zenoh's 0.5 s for the absent peer)
        assert opened_s - build_done_s > 0.3
    with pytest.raises(RuntimeError, match="closed"):  # the block closed it
        fc.subscribe(["HEARTBEAT"], lambda msg, key: None)


def test_the_bus_is_closed_when_the_build_beside_it_fails(config_dir):
    cfg = node_config(config_dir, "flight", free_local_endpoint(), ())
    with pytest.raises(ValueError, match="bad build"):
        with BusOpening(cfg, Codec(*keys.FLIGHT_CONTROLLER)) as opening:
            raise ValueError("bad build")
    with pytest.raises(RuntimeError, match="closed"):
        opening.result().subscribe(["HEARTBEAT"], lambda msg, key: None)


def test_an_open_that_fails_raises_in_the_callers_thread(config_dir):
    taken = free_local_endpoint()
    cfg = node_config(config_dir, "simulator", taken, ())
    with Bus(cfg, Codec(*keys.SIMULATOR)):
        with BusOpening(cfg, Codec(*keys.SIMULATOR)) as opening:  # the same listen endpoint
            with pytest.raises(Exception, match="(?i)address already in use"):
                opening.result()
