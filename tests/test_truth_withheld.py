"""Issue 22 item 3: flying on sensors, the fc may not read the simulator's truth. bus.toml's
readers table gives TANDEM_SIM_STATE and TANDEM_TRUTH_SAMPLES to the recorder and the ground
stations; a real tandem-sim's Zenoh session then never puts them to a session holding the
fc's certificate, while the recorder's gets them and the fc's still gets the rest (the sim's
HEARTBEAT). With timing.toml sensors = "truth" the sim gives them to the fc (the check can
fail). The bus's own subscribe refuses the withheld kinds as well."""

from __future__ import annotations

import time

import pytest

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.zenoh_auth import access_control, tls_locator
from tests.sil import Node, gcs, make_config_dir
from tests.test_security_zenoh import raw_session, wait_peers

pytestmark = pytest.mark.slow


def received_by(cfg, node) -> set[str]:
    """Message names a raw Zenoh session with ``node``'s certificate gets from the sim in 3 s."""
    bus = load_bus_config(cfg, env={})
    session = raw_session(tls_locator(bus.nodes.simulator), bus.keyring_path, node)
    got: set[str] = set()
    try:
        session.declare_subscriber("tandem/1/25/**", lambda s: got.add(str(s.key_expr)))
        assert wait_peers(session, 10.0) >= 1
        time.sleep(3.0)  # the parked sim re-publishes its state every 0.2 s, beats at 1 Hz
    finally:
        session.close()
    return {keys.parse_key(k)[2] for k in got}  # (addressed or not)


@pytest.mark.parametrize("sensors", ["simulated", "truth"])
def test_the_truth_reaches_the_fc_only_when_it_flies_on_it(tmp_path, sensors):
    cfg = make_config_dir(tmp_path, sensors=sensors)
    logs = tmp_path / "logs"
    logs.mkdir()
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], logs)
    try:
        assert gcs(cfg, "ping", "--node", "sim", "--timeout", "60").returncode == 0, sim.log()
        # a session as the fc (compose's healthcheck: ping --as fc) works without the truth
        as_fc = gcs(cfg, "ping", "--node", "sim", "--as", "fc", "--timeout", "20")
        assert as_fc.returncode == 0, as_fc.stderr
        fc_got = received_by(cfg, keys.FLIGHT_CONTROLLER)
        recorder_got = received_by(cfg, keys.RECORDER)
    finally:
        sim.stop()
    assert {"TANDEM_SIM_STATE", "HEARTBEAT"} <= recorder_got
    assert "HEARTBEAT" in fc_got  # the fc's session is connected and hears the sim
    if sensors == "simulated":
        assert "TANDEM_SIM_STATE" not in fc_got
    else:
        assert "TANDEM_SIM_STATE" in fc_got


def test_the_bus_refuses_to_subscribe_to_a_withheld_kind(tmp_path):
    cfg = load_bus_config(make_config_dir(tmp_path), env={}).with_endpoints(listen=(), connect=())
    with Bus(cfg, Codec(*keys.FLIGHT_CONTROLLER)) as bus:
        with pytest.raises(ValueError, match="readers table"):
            bus.subscribe(["TANDEM_SIM_STATE"], lambda m, k: None)
        bus.subscribe(["HEARTBEAT"], lambda m, k: None)  # the rest as before
    with Bus(cfg.with_reader("flight"), Codec(*keys.FLIGHT_CONTROLLER)) as bus:
        bus.subscribe(["TANDEM_SIM_STATE"], lambda m, k: None)


def test_the_access_control_denies_the_withheld_keys_both_ways():
    acl = access_control(
        [keys.SIMULATOR, keys.FLIGHT_CONTROLLER],
        withheld={keys.FLIGHT_CONTROLLER: ["TANDEM_SIM_STATE"]},
        refused=["TANDEM_SIM_STATE"],
    )
    deny = [r for r in acl["rules"] if r["permission"] == "deny"]
    assert {(r["flows"][0], tuple(r["key_exprs"])) for r in deny} == {
        ("egress", ("tandem/*/*/TANDEM_SIM_STATE/**",)),
        ("ingress", ("tandem/*/*/TANDEM_SIM_STATE/**",)),
    }
