"""A polled bus (``Bus(..., poll_s=...)``, the recorder's) delivers as a callback bus does."""

from __future__ import annotations

import threading

import pytest

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.dialect import mavlink
from tests.test_bus_drops import secure_bus_config, wait_until

HEARTBEAT = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def test_a_polled_bus_delivers_every_frame_in_order_from_its_poll_thread(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    seen, threads = [], set()

    def on_message(msg, k):
        seen.append(msg.get_seq())
        threads.add(threading.current_thread().name)

    with Bus(cfg, Codec(*keys.RECORDER), poll_s=0.02) as bus:
        bus.subscribe(None, on_message)  # all names, as the recorder
        q = bus.queue(["HEARTBEAT"])
        for _ in range(300):  # local subscribers see the session's own frames
            bus.publish(HEARTBEAT)
        assert wait_until(lambda: len(seen) == 300, timeout=10.0)
        assert seen == [i % 256 for i in range(300)]  # each verified once, in order
        assert threads == {"bus-poll"}
        assert [q.get(timeout=1.0)[0].get_seq() for _ in range(300)] == seen
        assert bus.drops == {}


def test_closing_a_polled_subscription_first_delivers_what_arrived(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    seen = []
    with Bus(cfg, Codec(*keys.RECORDER), poll_s=30.0) as bus:  # no poll before the close
        sub = bus.subscribe(["HEARTBEAT"], lambda m, k: seen.append(m.get_seq()))
        for _ in range(50):
            bus.publish(HEARTBEAT)
        sub.close()
        assert seen == list(range(50))
        bus.publish(HEARTBEAT)
        bus.poll()
        assert seen == list(range(50))  # closed: nothing more reaches it


def test_poll_s_must_be_positive(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    with pytest.raises(ValueError, match="poll_s"):
        Bus(cfg, Codec(*keys.RECORDER), poll_s=0.0)


def test_polled_names_are_polled_and_the_others_delivered_per_frame(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    threads: dict[str, set] = {"HEARTBEAT": set(), "STATUSTEXT": set()}
    seen = []

    def on_message(msg, k):
        seen.append(msg.get_type())
        threads[msg.get_type()].add(threading.current_thread().name)

    text = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"hello", 0, 0)
    with Bus(cfg, Codec(*keys.GROUND_STATION), poll_s=0.02, polled=["HEARTBEAT"]) as bus:
        bus.subscribe(["HEARTBEAT", "STATUSTEXT"], on_message)
        for _ in range(20):
            bus.publish(HEARTBEAT)
            bus.publish(text)
        assert wait_until(lambda: len(seen) == 40, timeout=10.0)
        assert seen.count("HEARTBEAT") == seen.count("STATUSTEXT") == 20
        assert threads["HEARTBEAT"] == {"bus-poll"}
        assert threads["STATUSTEXT"] and "bus-poll" not in threads["STATUSTEXT"]
        assert bus.drops == {}


def test_polled_names_need_poll_s_and_known_names(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    with pytest.raises(ValueError, match="poll_s"):
        Bus(cfg, Codec(*keys.GROUND_STATION), polled=["HEARTBEAT"])
    with pytest.raises(ValueError, match="unknown"):
        Bus(cfg, Codec(*keys.GROUND_STATION), poll_s=0.02, polled=["NO_SUCH_MESSAGE"])
