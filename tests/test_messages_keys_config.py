"""Key scheme (checked with Zenoh's own matching), node identities and the bus configuration."""

from __future__ import annotations

import time

import pytest
import zenoh

from common.config import ConfigError, default_config_dir
from messages import keys
from messages.config import NODE_ROLES, load_bus_config


def matches(sel: str, key: str) -> bool:
    return zenoh.KeyExpr(sel).intersects(zenoh.KeyExpr(key))


def test_keys_and_selectors_match_as_zenoh_matches_them():
    fc_status = keys.key(*keys.FLIGHT_CONTROLLER, "TANDEM_CONTROLLER_STATUS")
    sim_state = keys.key(*keys.SIMULATOR, "TANDEM_SIM_STATE")
    assert fc_status == "tandem/1/1/TANDEM_CONTROLLER_STATUS"
    by_name = keys.selector("TANDEM_SIM_STATE")
    by_sender = keys.selector(sender=keys.FLIGHT_CONTROLLER)
    assert matches(by_name, sim_state) and not matches(by_name, fc_status)
    assert matches(by_sender, fc_status) and not matches(by_sender, sim_state)
    assert matches(keys.selector(), fc_status) and matches(keys.selector(), sim_state)
    both = keys.selector("HEARTBEAT", keys.GROUND_STATION)
    assert matches(both, "tandem/255/190/HEARTBEAT") and not matches(both, "tandem/1/1/HEARTBEAT")
    assert keys.parse_key(sim_state) == (1, 25, "TANDEM_SIM_STATE")
    for bad in ("tandem/1/TANDEM_SIM_STATE", "other/1/1/X", "tandem/a/1/X"):
        with pytest.raises(ValueError):
            keys.parse_key(bad)


def test_node_identities_are_distinct_mavlink_senders():
    nodes = [keys.FLIGHT_CONTROLLER, keys.SIMULATOR, keys.GROUND_STATION, keys.RECORDER]
    assert len(set(nodes)) == 4
    assert keys.FLIGHT_CONTROLLER == (1, 1) and keys.GROUND_STATION == (255, 190)


def test_default_config_forms_a_mesh_of_the_node_roles():
    endpoints = {
        role: load_bus_config(node=role, env={}, verify_keyring=False) for role in NODE_ROLES
    }
    own = {role: cfg.listen for role, cfg in endpoints.items()}
    assert all(len(v) == 1 and v[0].startswith("tcp/127.0.0.1:") for v in own.values())
    assert len({v[0] for v in own.values()}) == len(NODE_ROLES)
    for role, cfg in endpoints.items():
        assert set(cfg.connect) == {own[r][0] for r in NODE_ROLES if r != role}
        assert cfg.mode == "peer" and not cfg.multicast_scouting and cfg.drop_fraction == 0.0
    tool = load_bus_config(env={}, verify_keyring=False)
    assert tool.listen == () and set(tool.connect) == {v[0] for v in own.values()}


def test_environment_and_command_line_override_endpoints():
    env = {
        "TANDEM_BUS_LISTEN": "tcp/0.0.0.0:7471",
        "TANDEM_BUS_CONNECT": "tcp/fc:7472, tcp/gcs:7473",
    }
    cfg = load_bus_config(node="simulator", env=env, verify_keyring=False)
    assert cfg.listen == ("tcp/0.0.0.0:7471",) and cfg.connect == ("tcp/fc:7472", "tcp/gcs:7473")
    assert load_bus_config(env={"TANDEM_BUS_CONNECT": ""}, verify_keyring=False).connect == ()
    cli = cfg.with_endpoints(connect=("tcp/127.0.0.1:9000",))
    assert cli.listen == cfg.listen and cli.connect == ("tcp/127.0.0.1:9000",)
    faulty = cfg.with_faults(0.2, drop_seed=3, drop_names=("TANDEM_SIM_STATE",))
    assert (faulty.drop_fraction, faulty.drop_seed, faulty.drop_names) == (
        0.2, 3, ("TANDEM_SIM_STATE",),
    )  # fmt: skip
    with pytest.raises(ValueError):
        cfg.with_faults(1.5)


def test_bad_bus_config_names_file_and_field(tmp_path):
    src = (default_config_dir() / "bus.toml").read_text()
    (tmp_path / "bus.toml").write_text(src.replace("drop_fraction = 0.0", "drop_fraction = 2.0"))
    with pytest.raises(ConfigError, match=r"bus\.toml: drop_fraction: .*out of range"):
        load_bus_config(tmp_path)
    (tmp_path / "bus.toml").write_text(src.replace('mode = "peer"', 'mode = "router"'))
    with pytest.raises(ConfigError, match=r"bus\.toml: mode: 'router' is not one of"):
        load_bus_config(tmp_path)
    (tmp_path / "bus.toml").write_text(src)
    with pytest.raises(ConfigError, match=r"bus\.toml: unknown node role 'pilot'"):
        load_bus_config(tmp_path, node="pilot")


def test_free_ports_are_below_the_ephemeral_range_and_stay_free_of_outgoing_connections():
    """A port handed out for a listener is one no outgoing connection can take meanwhile."""
    import socket

    from messages.config import EPHEMERAL_RANGE_FILE, free_local_ports

    low = int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    ports = free_local_ports(8)
    assert len(set(ports)) == 8 and all(20000 <= p < low - 1000 for p in ports)
    with socket.create_server(("127.0.0.1", 0)) as server:  # 50 outgoing connections
        clients = [socket.create_connection(server.getsockname()) for _ in range(50)]
        try:
            assert not {c.getsockname()[1] for c in clients} & set(ports)
            for p in ports:  # and each is still bindable for TCP and UDP
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    with socket.socket(socket.AF_INET, kind) as s:
                        s.bind(("127.0.0.1", p))
        finally:
            for c in clients:
                c.close()


def test_a_port_is_handed_out_once_per_process(tmp_path, monkeypatch):
    """Two calls never give the same port (the first caller's node may not have bound it
    yet): from a pool of 150 ports, two draws of 70 are disjoint; once HANDED_OUT_KEPT_S
    has passed, a port may come again (a long campaign does not run out)."""
    from messages import config

    small = tmp_path / "ip_local_port_range"
    small.write_text("21150\t60999\n")  # the pool: 20000..20149
    monkeypatch.setattr(config, "EPHEMERAL_RANGE_FILE", small)
    monkeypatch.setattr(config, "_handed_out", {})
    first, second = config.free_local_ports(70), config.free_local_ports(70)
    assert len(set(first)) == len(set(second)) == 70 and not set(first) & set(second)
    assert all(20000 <= p < 20150 for p in first + second)
    with pytest.raises(OSError, match="no 70 free loopback ports"):
        config.free_local_ports(70)  # 10 left
    monkeypatch.setattr(config, "HANDED_OUT_KEPT_S", 0.0)
    time.sleep(0.01)
    assert len(set(config.free_local_ports(70))) == 70
