"""Signing against pymavlink's independent implementation, replay windows and link claims that
survive restarts, the key ring's files and permissions, the role table, and the bus applying all
of it between two real Zenoh sessions."""

from __future__ import annotations

import os

import pytest

from common.config import ConfigError
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, load_bus_config, role_table
from messages.dialect import mavlink
from messages.keyring import (
    KeyRingError,
    describe,
    ensure_keyring,
    key_path,
    load_keyring,
    read_key,
    rotate_key,
)
from messages.signing import (
    LinkClaim,
    ReplayWindows,
    now_timestamp,
    sign_frame,
    signature_fields,
    signature_matches,
)
from tests.sil import make_config_dir, wait_until
from tests.test_bus_processes import sim_state

KEY = bytes(range(32))
HEARTBEAT = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3)
SECURE = {"bus.toml": [(r"^enabled = (true|false)", "enabled = true")]}
FRAME_LAYER = {
    "bus.toml": [
        (r"^enabled = (true|false)", "enabled = true"),
        (r"^zenoh_tls = (true|false)", "zenoh_tls = false"),
    ]
}


def pymavlink_receiver(secret_key: bytes) -> mavlink.MAVLink:
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = secret_key
    rx.signing.timestamp = 0
    return rx


def test_our_signatures_verify_in_pymavlink_and_pymavlinks_in_ours():
    frame = sign_frame(Codec(255, 190).encode(HEARTBEAT), KEY, link_id=5, timestamp=123_456)
    assert signature_fields(frame) == (5, 123_456) and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
    msg = pymavlink_receiver(KEY).decode(bytearray(frame))  # pymavlink's own check
    assert msg.get_srcSystem() == 255 and msg.type == mavlink.MAV_TYPE_GCS
    with pytest.raises(mavlink.MAVError):
        pymavlink_receiver(bytes(32)).decode(bytearray(frame))
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.signing.secret_key, tx.signing.link_id, tx.signing.sign_outgoing = KEY, 2, True
    tx.signing.timestamp = 777
    theirs = bytes(HEARTBEAT.pack(tx))
    assert signature_matches(theirs, KEY) and not signature_matches(theirs, bytes(32))
    assert signature_fields(theirs) == (2, 777)


def test_replay_windows_refuse_old_and_stale_timestamps_and_survive_a_restart(tmp_path):
    path = tmp_path / "replay" / "1-1.json"
    now = now_timestamp()
    w = ReplayWindows(path, max_new_stream_lag_s=60.0)
    stream = (255, 190, 0, 76)
    assert w.check(stream, now, b"a") is None
    assert w.check(stream, now, b"a") == "duplicate"  # the same frame via a second subscriber
    assert w.check(stream, now, b"b") == "replayed"  # same timestamp, another frame
    assert w.check(stream, now - 1, b"c") == "replayed"
    assert w.check(stream, now + 1, b"d") is None
    assert w.check((255, 190, 1, 76), now - 61 * 100_000, b"e") == "stale"  # new stream, old
    assert w.check((255, 190, 1, 76), now - 59 * 100_000, b"f") is None
    w.save()
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    restarted = ReplayWindows(path, max_new_stream_lag_s=60.0)
    assert restarted.check(stream, now + 1, b"d") == "replayed"  # accepted before the restart
    assert restarted.check(stream, now + 2, b"g") is None


@pytest.mark.skipif(os.geteuid() != 0, reason="only root creates files for another user")
def test_state_root_writes_stays_with_the_state_directorys_owner(tmp_path):
    """A compose healthcheck runs as root in the recorder's container while the recorder runs
    as uid 1000 on the same state directory: every file and directory root makes there must
    stay the directory owner's, or the node can no longer read or lock its own state."""
    state = tmp_path / "state"
    state.mkdir(mode=0o700)
    os.chown(state, 1234, 99)
    w = ReplayWindows(state / "replay" / "255-191.json", max_new_stream_lag_s=60.0)
    assert w.check((1, 25, 0, 52520), now_timestamp(), b"a") is None
    w.save()
    LinkClaim(state, 255, 191).release()
    made = list(state.rglob("*"))
    assert {p.name for p in made} >= {"replay", "255-191.json", "links", "255-191-0"}
    assert {(p.stat().st_uid, p.stat().st_gid) for p in made} == {(1234, 99)}


def test_link_claims_are_exclusive_and_timestamps_never_go_back(tmp_path):
    a = LinkClaim(tmp_path, 1, 1)
    b = LinkClaim(tmp_path, 1, 1)
    assert (a.link_id, b.link_id) == (0, 1)
    future = now_timestamp() + 10**9  # as if the clock had been ahead
    a.store(future)
    a.release()
    again = LinkClaim(tmp_path, 1, 1)
    assert again.link_id == 0 and again.stored_timestamp == future
    b.release()
    again.release()


def test_key_ring_files_permissions_rotation(tmp_path):
    ring = tmp_path / "keys"
    created = ensure_keyring(ring, [(1, 1), (1, 25)])
    assert created == [(1, 1), (1, 25)] and ensure_keyring(ring, [(1, 1)]) == []
    assert oct(ring.stat().st_mode & 0o777) == "0o700"
    path = key_path(ring, (1, 1))
    assert oct(path.stat().st_mode & 0o777) == "0o600" and len(read_key(path)) == 32
    old = load_keyring(ring)[(1, 1)]
    rotate_key(ring, (1, 1))
    assert load_keyring(ring)[(1, 1)] != old and oct(path.stat().st_mode & 0o777) == "0o600"
    assert [n for n, _, _ in describe(ring)] == [(1, 1), (1, 25)]
    path.chmod(0o640)
    with pytest.raises(KeyRingError, match=r"1-1\.key.*mode 0640.*chmod 600"):
        load_keyring(ring)
    path.chmod(0o600)
    path.write_text("not a key\n")
    with pytest.raises(KeyRingError, match="64 hex digits"):
        load_keyring(ring)
    ring.chmod(0o777)
    with pytest.raises(KeyRingError, match="writable by others"):
        load_keyring(ring)
    with pytest.raises(KeyRingError, match="no key ring"):
        load_keyring(tmp_path / "absent")


def test_load_bus_config_refuses_loose_keys_and_a_missing_ring(tmp_path):
    cfg = make_config_dir(tmp_path, **SECURE)
    assert load_bus_config(cfg, env={}).security.enabled
    key_path(cfg / "keys", keys.FLIGHT_CONTROLLER).chmod(0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        load_bus_config(cfg, node="flight", env={})
    with pytest.raises(ConfigError, match="no key ring"):
        load_bus_config(cfg, env={"TANDEM_KEYRING": str(tmp_path / "elsewhere")})
    ring, created = ensure_local_keyring(cfg, env={"TANDEM_KEYRING": str(tmp_path / "new")})
    assert ring == tmp_path / "new" and len(created) == 5


def test_role_table_of_the_shipped_config():
    table = role_table(load_bus_config(env={}, verify_keyring=False).security)
    assert table.senders_of("TANDEM_SIM_STATE") == {keys.SIMULATOR}
    assert table.senders_of("HIL_ACTUATOR_CONTROLS") == {keys.FLIGHT_CONTROLLER}
    assert table.senders_of("COMMAND_LONG") == {keys.GROUND_STATION, keys.MAVLINK_BRIDGE}
    assert table.senders_of("HEARTBEAT/GCS") == {keys.GROUND_STATION, keys.MAVLINK_BRIDGE}
    assert keys.RECORDER in table.senders_of("STATUSTEXT")  # not listed: any known identity
    assert table.allowed(keys.GROUND_STATION, HEARTBEAT)
    assert not table.allowed(keys.RECORDER, HEARTBEAT)  # a GCS heartbeat from the recorder
    recorder_beat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4, 3
    )
    assert table.allowed(keys.RECORDER, recorder_beat)
    assert not table.allowed(keys.NodeId(66, 1), recorder_beat)  # unknown identity
    assert table.allowed(keys.SIMULATOR, sim_state(3))
    assert not table.allowed(keys.FLIGHT_CONTROLLER, sim_state(3))


def test_two_buses_sign_verify_and_a_bus_without_a_key_only_listens(tmp_path):
    from messages.config import free_local_endpoint

    cfg_dir = make_config_dir(tmp_path, **FRAME_LAYER)  # a keyless identity has no certificate
    a_end, b_end = free_local_endpoint(), free_local_endpoint()
    base = load_bus_config(cfg_dir, env={})
    with (
        Bus(
            base.with_endpoints(listen=(a_end,), connect=(b_end,)), Codec(*keys.GROUND_STATION)
        ) as gcs,
        Bus(
            base.with_endpoints(listen=(b_end,), connect=(a_end,)), Codec(*keys.FLIGHT_CONTROLLER)
        ) as fc,
        Bus(base.with_endpoints(listen=(), connect=(a_end, b_end)), Codec(250, 250)) as listener,
    ):
        got = fc.queue(["HEARTBEAT"], sender=keys.GROUND_STATION)
        both = fc.queue(None)  # overlapping subscription: each frame verified once, given to both
        heard = listener.queue(["HEARTBEAT"])
        assert wait_until(lambda: gcs.peer_count() >= 2 and fc.peer_count() >= 2)
        assert wait_until(lambda: gcs.publish(HEARTBEAT) and got.get(timeout=0.1) is not None)
        for _ in range(20):
            gcs.publish(HEARTBEAT)
        assert wait_until(lambda: len(got) == 20 and len(heard) >= 20)
        assert wait_until(lambda: len(both) >= 21)
        assert fc.drops == {} and listener.drops == {}
        with pytest.raises(KeyRingError, match="may listen but not publish"):
            listener.publish(HEARTBEAT)
    replay = cfg_dir / "keys" / "state" / "replay" / "1-1.json"
    assert replay.is_file() and os.stat(replay).st_mode & 0o077 == 0


def test_keys_command_creates_lists_and_rotates(tmp_path, capsys):
    from messages import keyadmin

    cfg = make_config_dir(tmp_path, **SECURE)
    ring = cfg / "keys"
    before = read_key(key_path(ring, keys.FLIGHT_CONTROLLER))
    assert keyadmin.main(["rotate", "fc", "66/1", "--config", str(cfg)]) == 2
    assert "66/1" in capsys.readouterr().err
    assert read_key(key_path(ring, keys.FLIGHT_CONTROLLER)) == before  # nothing rotated
    assert keyadmin.main(["rotate", "fc", "--config", str(cfg)]) == 0
    assert read_key(key_path(ring, keys.FLIGHT_CONTROLLER)) != before
    capsys.readouterr()
    assert keyadmin.main(["list", "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert out.count(" tls\n") == 5 and "  1/1   fc " in out


def test_keys_create_owner_gives_the_ring_and_its_state_to_a_container_user(tmp_path, capsys):
    """compose's `keys` service runs `keys create --owner UID:GID` as root: the containers'
    user must own every file (the key checks refuse another owner) and its state directory."""
    from messages import keyadmin

    cfg = make_config_dir(tmp_path, **SECURE)
    ring = tmp_path / "compose-keys"
    state = ring / "state"
    env = {"TANDEM_KEYRING": str(ring), "TANDEM_SECURITY_STATE": str(state)}
    argv = ["create", "--owner", "1234:99", "--config", str(cfg)]
    with pytest.MonkeyPatch.context() as mp:
        for name, value in env.items():
            mp.setenv(name, value)
        code = keyadmin.main(argv)
    err = capsys.readouterr().err
    if os.geteuid() != 0:  # only root may give files away: a clear refusal, exit 2
        assert code == 2 and "--owner 1234:99" in err and "root" in err
        return
    assert code == 0, err
    files = [ring, state, *ring.rglob("*")]
    assert len(files) > 12 and state.is_dir()
    assert {(p.stat().st_uid, p.stat().st_gid) for p in files} == {(1234, 99)}
    assert all(p.stat().st_mode & 0o077 == 0 for p in files if p.name.endswith(".key"))
    with pytest.raises(SystemExit):
        keyadmin.main(["create", "--owner", "root", "--config", str(cfg)])
    assert "expected UID:GID" in capsys.readouterr().err


def test_role_table_decides_per_command_where_a_command_is_listed():
    table = role_table(load_bus_config(env={}, verify_keyring=False).security)
    request = mavlink.MAVLink_command_long_message(
        1, 25, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 52521, 0, 0, 0, 0, 0, 0
    )
    disarm = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
    )
    assert table.allowed(keys.RECORDER, request) and table.allowed(keys.GROUND_STATION, request)
    assert not table.allowed(keys.RECORDER, disarm) and table.allowed(keys.GROUND_STATION, disarm)


def test_security_can_be_switched_only_explicitly(tmp_path):
    cfg = make_config_dir(tmp_path, **SECURE)
    assert not load_bus_config(cfg, env={"TANDEM_BUS_SECURITY": "off"}).security.enabled
    assert load_bus_config(cfg, env={"TANDEM_BUS_SECURITY": "on"}).security.enabled
    with pytest.raises(ConfigError, match="TANDEM_BUS_SECURITY"):
        load_bus_config(cfg, env={"TANDEM_BUS_SECURITY": "0"})
