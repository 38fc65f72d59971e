"""Issue 24, item 3: certificates pinned per identity. Each identity's certificate is
self-signed and the trust bundle ``ca.pem`` holds the current ones only: after `tandem-gcs keys
rotate recorder`, a real tandem-sim refuses a TLS link with the recorder's old certificate and
accepts the new one. A CA key of the first layout is checked like every private key and retired
by `keys create`, which re-issues the certificates it signed."""

from __future__ import annotations

import shutil

import pytest

from common.config import ConfigError
from messages import keyadmin, keys
from messages.config import load_bus_config
from messages.keyring import CA_KEY, tls_files
from messages.zenoh_auth import tls_locator
from tests.sil import Node, gcs, make_config_dir
from tests.test_security_zenoh import raw_session, wait_peers

SECURE = {"bus.toml": [(r"^enabled = (true|false)", "enabled = true")]}


@pytest.mark.slow
def test_a_rotated_certificate_cannot_link(tmp_path):
    cfg = make_config_dir(tmp_path, **SECURE)
    ring = load_bus_config(cfg, env={}).keyring_path
    old = tmp_path / "old"
    old.mkdir(mode=0o700)
    for path in tls_files(ring, keys.RECORDER):
        shutil.copy2(path, old / path.name)
    rotated = gcs(cfg, "keys", "rotate", "recorder")
    assert rotated.returncode == 0, rotated.stderr
    shutil.copy2(ring / "ca.pem", old / "ca.pem")  # the attacker trusts the current bundle
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    sessions = []
    try:
        assert gcs(cfg, "ping", "--node", "sim", "--timeout", "60").returncode == 0, sim.log()
        endpoint = tls_locator(load_bus_config(cfg, env={}).nodes.simulator)
        stale = raw_session(endpoint, old, keys.RECORDER)
        sessions.append(stale)
        assert wait_peers(stale, 3.0) == 0  # the old certificate opens no link
        current = raw_session(endpoint, ring, keys.RECORDER)
        sessions.append(current)
        assert wait_peers(current, 10.0) == 1  # the new one does (the check can fail)
    finally:
        for s in sessions:
            s.close()
        sim.stop()


def test_a_loose_ca_key_is_refused_and_keys_create_retires_it(tmp_path, capsys):
    cfg = make_config_dir(tmp_path, **SECURE)
    ring = load_bus_config(cfg, env={}).keyring_path
    assert not (ring / CA_KEY).exists()  # no CA key is kept
    assert (ring / "ca.pem").read_text().count("BEGIN CERTIFICATE") == 6  # 5 nodes + router
    legacy = ring / CA_KEY
    legacy.write_text("-----BEGIN PRIVATE KEY-----\n")
    legacy.chmod(0o644)
    with pytest.raises(ConfigError, match=rf"{legacy}: CA private key has mode 0644"):
        load_bus_config(cfg, node="simulator", env={})
    legacy.chmod(0o600)
    signed_by_it = tls_files(ring, keys.SIMULATOR)[1].read_text()
    assert keyadmin.main(["create", "--config", str(cfg)]) == 0
    assert not legacy.exists()
    assert tls_files(ring, keys.SIMULATOR)[1].read_text() != signed_by_it  # re-issued
    assert load_bus_config(cfg, node="simulator", env={}).security.zenoh_tls
    capsys.readouterr()
