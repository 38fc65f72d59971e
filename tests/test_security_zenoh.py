"""The second wall (issue 12): Zenoh sessions authenticate with the ring's TLS certificates and
Zenoh's access control admits a put only from the owner of its key. Against a real tandem-sim
with the shipped security settings: sessions without credentials never reach it; a session
with the recorder's certificate reaches it, but its put of an armed HIL_ACTUATOR_CONTROLS on the
fc's key -- correctly signed with the fc's real key, so only Zenoh can stop it -- never arrives
(the simulator stays WAITING); the same frame from a session holding the fc's certificate
starts the physics (the check can fail)."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from messages import keys
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from messages.keyring import key_path, read_key, tls_files
from messages.signing import now_timestamp, sign_frame
from messages.zenoh_auth import tls_locator
from tests.sil import Node, Tap, gcs, make_config_dir

pytestmark = pytest.mark.slow


def raw_session(endpoint: str, keyring=None, node=None) -> zenoh.Session:
    """A bare Zenoh peer connecting to ``endpoint``; TLS with ``node``'s certificate if given."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if keyring is not None:
        ca, crt, key = tls_files(keyring, node or keys.FLIGHT_CONTROLLER)
        if node is None:
            crt = key = None
        tls = {"root_ca_certificate": str(ca), "enable_mtls": True, "verify_name_on_connect": False}
        if crt is not None:
            tls.update(connect_certificate=str(crt), connect_private_key=str(key))
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


def wait_peers(session: zenoh.Session, timeout: float) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not session.info.peers_zid():
        time.sleep(0.05)
    return len(session.info.peers_zid())


def test_only_the_key_owners_certificate_can_put_on_its_keys(tmp_path):
    cfg = make_config_dir(
        tmp_path, **{"bus.toml": [(r"^enabled = (true|false)", "enabled = true")]}
    )
    bus = load_bus_config(cfg, env={})
    assert bus.security.zenoh_tls  # the shipped default
    ring = bus.keyring_path
    sim_tcp = bus.nodes.simulator
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    tap = Tap(cfg, ["TANDEM_SIM_STATE"])
    sessions = []
    try:
        assert gcs(cfg, "ping", "--node", "sim", "--timeout", "60").returncode == 0, sim.log()
        # no credentials: plain TCP to the TLS port, and TLS without a client certificate
        for s in (raw_session(sim_tcp), raw_session(tls_locator(sim_tcp), ring, None)):
            sessions.append(s)
            assert wait_peers(s, 3.0) == 0
        start = mav.MAVLink_hil_actuator_controls_message(0, [0.6] * 8 + [0.0] * 8, 129, 1)
        fc_key = read_key(key_path(ring, keys.FLIGHT_CONTROLLER))

        def armed_command() -> bytes:
            plain = Codec(*keys.FLIGHT_CONTROLLER).encode(start)
            return sign_frame(plain, fc_key, 200, now_timestamp())

        def status() -> int:
            states = tap.of("TANDEM_SIM_STATE")
            return states[-1].sim_status if states else -1

        hil_key = keys.key(*keys.FLIGHT_CONTROLLER, "HIL_ACTUATOR_CONTROLS", keys.SIMULATOR)
        intruder = raw_session(tls_locator(sim_tcp), ring, keys.RECORDER)
        sessions.append(intruder)
        assert wait_peers(intruder, 10.0) == 1  # a ring member: the link opens
        for _ in range(20):
            intruder.put(hil_key, armed_command())
            time.sleep(0.05)
        time.sleep(1.0)
        assert status() == mav.TANDEM_SIM_STATUS_WAITING, status()
        owner = raw_session(tls_locator(sim_tcp), ring, keys.FLIGHT_CONTROLLER)
        sessions.append(owner)
        assert wait_peers(owner, 10.0) == 1
        deadline = time.monotonic() + 10
        while status() == mav.TANDEM_SIM_STATUS_WAITING and time.monotonic() < deadline:
            owner.put(hil_key, armed_command())
            time.sleep(0.05)
        assert status() != mav.TANDEM_SIM_STATUS_WAITING  # the owner's frame was obeyed
    finally:
        for s in sessions:
            s.close()
        tap.close()
        sim.stop()
