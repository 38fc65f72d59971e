"""Issue 24's replay-window rules, one by one on the real ReplayWindows and files (the stacks
are in tests/test_security_replay.py): the future bound, streams judged by the clock alone,
windows per key generation, an old file's poisoned window discarded, the crash lease, resent
frames counted; and a refusal that is not a security check (key_mismatch) reported by STATUSTEXT."""

from __future__ import annotations

import json
import os
import time

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import free_local_endpoint
from messages.dialect import mavlink
from messages.signing import TIMESTAMP_UNITS_PER_S, ReplayWindows, now_timestamp
from tests.test_bus_drops import raw_session, secure_bus_config, signed, wait_until

S = TIMESTAMP_UNITS_PER_S
GCS_STREAM = (255, 190, 0, 76)


def test_the_future_bound_and_no_stream_judged_by_another(tmp_path):
    w = ReplayWindows(tmp_path / "1-1.json", 60.0, max_future_s=5.0)
    now = now_timestamp()
    assert w.check(GCS_STREAM, now + 365 * 86400 * S, b"a") == "future"
    assert w.check(GCS_STREAM, now + 4 * S, b"b") is None  # within the bound
    # another stream of the same sender, a new link: judged against the clock only
    assert w.check((255, 190, 1, 76), now, b"c") is None
    assert w.check((255, 190, 0, 0), now, b"d") is None


def test_windows_belong_to_the_key_generation_and_poisoned_old_files_are_cured(tmp_path):
    path = tmp_path / "1-1.json"
    now = now_timestamp()
    w = ReplayWindows(path, 60.0, 5.0, {(255, 190): "old"})
    assert w.check(GCS_STREAM, now, b"a") is None
    w.close()
    again = ReplayWindows(path, 60.0, 5.0, {(255, 190): "old"})
    assert again.check(GCS_STREAM, now, b"b") == "replayed"
    again.close()
    rotated = ReplayWindows(path, 60.0, 5.0, {(255, 190): "new"})
    assert rotated.check(GCS_STREAM, now, b"c") is None  # a rotation starts fresh
    rotated.close()
    # the first file format, with a window a year ahead that a poisoning frame set
    path.write_text(json.dumps({"255-190-0-76": now + 365 * 86400 * S, "1-25-0-0": now}))
    cured = ReplayWindows(path, 60.0, 5.0, {(255, 190): "new", (1, 25): "sim"})
    assert cured.check(GCS_STREAM, now_timestamp(), b"d") is None
    assert cured.check((1, 25, 0, 0), now, b"e") == "replayed"  # the sound window is kept


def test_a_process_that_died_leaves_a_floor_above_all_it_accepted(tmp_path):
    path = tmp_path / "1-1.json"
    crashed = ReplayWindows(path, 60.0, 5.0)
    accepted = now_timestamp()
    assert crashed.check(GCS_STREAM, accepted, b"a") is None  # not saved: lost with the crash
    lease = (tmp_path / "1-1.lease.0").read_text()
    os.close(crashed._lease_fd)  # as a crash leaves it: the lock goes, the lease stays
    restarted = ReplayWindows(path, 60.0, 5.0)
    assert restarted.floor == int(lease) >= accepted
    assert restarted.check(GCS_STREAM, accepted, b"a") == "before_restart"
    other = ReplayWindows(path, 60.0, 5.0)  # another process of the identity: the same floor
    assert other.floor == restarted.floor
    assert restarted.check(GCS_STREAM, restarted.floor + 1, b"b") is None
    restarted.close()
    other.close()
    clean = ReplayWindows(path, 60.0, 5.0)  # after clean stops the floor stays where it was
    assert clean.floor == int(lease)


def test_a_resent_frame_is_replayed_and_the_same_put_on_a_second_subscriber_is_not(tmp_path):
    w = ReplayWindows(None, 60.0, 5.0)
    now = now_timestamp()
    assert w.check(GCS_STREAM, now, b"a", via=1) is None
    assert w.check(GCS_STREAM, now, b"a", via=2) == "duplicate"  # delivered once, not counted
    assert w.check(GCS_STREAM, now, b"a", via=1) == "replayed"  # sent again: counted


def test_a_key_mismatch_is_reported_by_statustext(tmp_path):
    endpoint = free_local_endpoint()
    _, cfg = secure_bus_config(tmp_path)
    with Bus(cfg.with_endpoints(listen=(endpoint,), connect=()), Codec(*keys.RECORDER)) as bus:
        texts = bus.queue(["STATUSTEXT"])
        bus.queue(["HEARTBEAT"])  # the key the bad frames come on
        raw = raw_session(endpoint)
        try:
            assert wait_until(lambda: bus.peer_count() == 1)
            hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
            sim_frame = signed(cfg, keys.SIMULATOR, Codec(*keys.SIMULATOR).encode(hb))
            fc_key = keys.key(*keys.FLIGHT_CONTROLLER, "HEARTBEAT")
            pub = raw.declare_publisher(fc_key)
            assert wait_until(lambda: pub.matching_status)
            deadline = time.monotonic() + 10
            got = None
            while got is None and time.monotonic() < deadline:
                pub.put(sim_frame)  # the sim's frame on the fc's key
                item = texts.get(timeout=0.2)
                if item is not None and "key_mismatch" in str(item[0].text):
                    got = item[0]
        finally:
            raw.close()
        assert got is not None, bus.drops
        assert bus.drops[fc_key]["key_mismatch"] >= 1
        assert str(got.text).startswith("bus: ")
        assert (got.get_srcSystem(), got.get_srcComponent()) == tuple(keys.RECORDER)
