"""Bad bytes on the bus are dropped and counted per key and reason, never raised into the node."""

from __future__ import annotations

import json

import zenoh

from messages import keys
from messages.bus import DROP_REASONS, Bus
from messages.codec import Codec
from messages.config import free_local_endpoint, load_bus_config
from messages.dialect import mavlink
from messages.keyring import key_path, read_key
from messages.signing import now_timestamp, sign_frame
from tests.sil import make_config_dir, wait_until
from tests.test_messages_codec import garbage

HEARTBEAT = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def raw_session(connect: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


FRAME_LAYER = {
    "bus.toml": [
        (r"^enabled = (true|false)", "enabled = true"),
        (r"^zenoh_tls = (true|false)", "zenoh_tls = false"),
    ]
}
"""Frame signing on, Zenoh TLS off: raw sessions reach the bus, the frame layer is tested."""


def secure_bus_config(tmp_path, **kwargs):
    """A private config dir with frame security on (its own key ring), for a test bus."""
    cfg_dir = make_config_dir(tmp_path, **FRAME_LAYER)
    return cfg_dir, load_bus_config(cfg_dir, env={}, **kwargs)


def signed(cfg, node, frame: bytes, timestamp: int | None = None) -> bytes:
    """``frame`` signed with ``node``'s key from the ring of ``cfg`` (link 7)."""
    secret_key = read_key(key_path(cfg.keyring_path, node))
    return sign_frame(frame, secret_key, 7, timestamp or now_timestamp())


def test_garbage_from_another_session_is_counted_and_valid_frames_still_arrive(tmp_path):
    endpoint = free_local_endpoint()
    _, cfg = secure_bus_config(tmp_path)
    cfg = cfg.with_endpoints(listen=(endpoint,), connect=())
    with Bus(cfg, Codec(*keys.GROUND_STATION)) as bus:
        got = bus.queue(None)
        raw = raw_session(endpoint)
        try:
            assert wait_until(lambda: bus.peer_count() == 1)
            fc_key = keys.key(*keys.FLIGHT_CONTROLLER, "HEARTBEAT")
            pub = raw.declare_publisher(
                fc_key,
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            # The subscription must be known to the raw session before anything counts.
            fc_codec = Codec(*keys.FLIGHT_CONTROLLER)

            def probe():
                return signed(cfg, keys.FLIGHT_CONTROLLER, fc_codec.encode(HEARTBEAT))

            assert wait_until(lambda: pub.put(probe()) or got.get(timeout=0.05) is not None)
            while got.get(timeout=0.2) is not None:
                pass
            bad = garbage(10_000, seed=9)
            for data in bad:
                pub.put(data)
            sim_frame = signed(cfg, keys.SIMULATOR, Codec(*keys.SIMULATOR).encode(HEARTBEAT))
            pub.put(sim_frame)  # valid frame, but its sender is not the key's
            raw.put("tandem/one/1/HEARTBEAT", probe())  # not a tandem key
            pub.put(probe())  # a good frame after all of it
            # (the bus's own rate-limited STATUSTEXT about the drops may come first)
            item = got.get(timeout=30.0)
            while item is not None and item[1] == keys.key(*keys.GROUND_STATION, "STATUSTEXT"):
                item = got.get(timeout=30.0)
            assert item is not None and item[1] == fc_key
            assert item[0].get_srcComponent() == keys.FLIGHT_CONTROLLER.compid

            def total():
                return sum(sum(r.values()) for r in bus.drops.values())

            assert wait_until(lambda: total() == 10_002), bus.drops
        finally:
            raw.close()
        drops = bus.drops
        assert set(drops) == {fc_key, "tandem/one/1/HEARTBEAT"}
        assert sum(drops[fc_key].values()) == 10_001
        # key_mismatch: the sim's frame and mutated 1/25 frames that still parse
        assert drops[fc_key]["key_mismatch"] >= 1 and drops["tandem/one/1/HEARTBEAT"] == {
            "bad_key": 1
        }
        assert set(drops[fc_key]) <= set(DROP_REASONS)


def test_a_raising_callback_is_counted_and_the_bus_keeps_delivering(tmp_path):
    endpoint = free_local_endpoint()
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(endpoint,), connect=())
    seen = []

    def fragile(msg, k):
        seen.append(msg.get_seq())
        if len(seen) == 1:
            raise RuntimeError("node bug")

    with Bus(cfg, Codec(*keys.RECORDER)) as bus:
        bus.subscribe(["HEARTBEAT"], fragile)
        q = bus.queue(["HEARTBEAT"])
        bus.publish(HEARTBEAT)  # local subscribers see the session's own frames
        bus.publish(HEARTBEAT)
        assert q.get(timeout=5.0) and q.get(timeout=5.0)
        assert wait_until(lambda: len(seen) == 2)
        own_key = keys.key(*keys.RECORDER, "HEARTBEAT")
        assert bus.drops == {own_key: {"callback_error": 1}}


def test_queue_overflow_drops_the_oldest_and_counts_it(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    with Bus(cfg, Codec(*keys.RECORDER)) as bus:
        q = bus.queue(["HEARTBEAT"], maxsize=3)
        for _ in range(5):
            bus.publish(HEARTBEAT)
        own_key = keys.key(*keys.RECORDER, "HEARTBEAT")
        assert wait_until(lambda: bus.drops.get(own_key, {}).get("queue_full") == 2)
        assert [q.get(timeout=1.0)[0].get_seq() for _ in range(3)] == [2, 3, 4]
        assert q.get(timeout=0) is None


def test_injected_drops_hit_only_the_named_messages_and_are_seeded(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    cfg = cfg.with_faults(0.5, drop_seed=42, drop_names=("HEARTBEAT",))
    outcomes = []
    for _ in range(2):
        with Bus(cfg, Codec(*keys.RECORDER)) as bus:
            outcomes.append([bus.publish(HEARTBEAT) for _ in range(200)])
            text = mavlink.MAVLink_statustext_message(6, b"kept", 0, 0)
            assert all(bus.publish(text) for _ in range(50))
            injected = bus.drops[keys.key(*keys.RECORDER, "HEARTBEAT")]["injected"]
            assert injected == outcomes[-1].count(False)
    assert outcomes[0] == outcomes[1]  # same seed, same drops
    assert 60 <= outcomes[0].count(False) <= 140
