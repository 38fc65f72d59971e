"""Addressed frames on the real bus (Zenoh peer sessions over mutual TLS, signed frames):
the lockstep exchange reaches its addressee only, read on the reader's own thread
(messages.inbox), and its public copies reach everyone else (messages.copies)."""

from __future__ import annotations

import contextlib
import queue
import threading
import time

import pytest

from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, free_local_endpoint, load_bus_config
from messages.copies import TelemetryCopies
from messages.dialect import mavlink
from messages.inbox import NodeInbox
from messages.memory_bus import MemoryNetwork
from tests.sil import make_config_dir

SIM, FC, REC = keys.SIMULATOR, keys.FLIGHT_CONTROLLER, keys.RECORDER


def command(t_us: int) -> mavlink.MAVLink_hil_actuator_controls_message:
    return mavlink.MAVLink_hil_actuator_controls_message(t_us, [0.5] * 8 + [0.0] * 8, 0, 1)


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    """Three buses as the sim, the fc and the recorder, all linked (the shipped security)."""
    cfg_dir = make_config_dir(tmp_path_factory.mktemp("addressed"))
    ensure_local_keyring(cfg_dir, env={})
    base = load_bus_config(cfg_dir, env={}).with_reader("flight")
    ends = [free_local_endpoint() for _ in range(3)]
    buses = [
        Bus(base.with_endpoints(listen=(ends[i],), connect=tuple(ends[:i])), Codec(*who))
        for i, who in enumerate((SIM, FC, REC))
    ]
    deadline = time.monotonic() + 30.0  # every bus linked to the other two (TLS handshakes
    while time.monotonic() < deadline and min(b.peer_count() for b in buses) < 2:  # on a
        time.sleep(0.05)  # loaded machine: a frame sent before its link is up is lost)
    assert min(b.peer_count() for b in buses) == 2, [b.peer_count() for b in buses]
    time.sleep(0.5)  # (the subscriptions declared over the new links)
    yield dict(zip(("sim", "fc", "rec"), buses, strict=True))
    for bus in buses:
        bus.close()


def wait_for(q: queue.Queue, timeout: float = 5.0):
    return q.get(timeout=timeout)[0]


def drops_of(bus: Bus, key: str, inbox: NodeInbox | None = None, timeout: float = 5.0) -> dict:
    """``bus``'s drop counts of ``key`` once there are any (frames of two senders come on two
    links: the other's frame may be in before this one is refused), else {}. ``inbox``: the
    FIFO inbox that refuses it, read meanwhile (its frames are decoded, and refused, only as
    they are read: one that came after the frame the test waited for is still unread)."""
    deadline = time.monotonic() + timeout
    while key not in bus.drops and time.monotonic() < deadline:
        if inbox is not None:
            with contextlib.suppress(queue.Empty):
                inbox.get_nowait()
        time.sleep(0.01)
    return bus.drops.get(key, {})


def test_an_addressed_frame_reaches_its_addressee_alone(mesh):
    sim_inbox = NodeInbox(mesh["sim"].addressed_frames(["HIL_ACTUATOR_CONTROLS"], FC))
    public, other = queue.Queue(), queue.Queue()
    subs = [
        mesh["rec"].subscribe(None, lambda m, k: public.put((m, k))),
        mesh["sim"].subscribe(["HIL_ACTUATOR_CONTROLS"], lambda m, k: other.put((m, k))),
    ]
    try:
        time.sleep(0.5)  # the declarations reach the publisher
        mesh["fc"].publish(command(1000), to=SIM)
        got = sim_inbox.get(timeout=5.0)
        assert got.get_type() == "HIL_ACTUATOR_CONTROLS" and got.time_usec == 1000
        mesh["fc"].publish(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        assert wait_for(public).get_type() == "HEARTBEAT"  # the recorder hears public frames
        assert public.empty() and other.empty()  # ... and neither it nor a plain one the other
    finally:
        sim_inbox.close()
        for sub in subs:
            sub.close()


def test_the_inbox_times_out_and_wakes_for_a_handed_item(mesh):
    inbox = NodeInbox(mesh["fc"].addressed_frames(["TANDEM_SIM_STATE"], SIM), period_s=0.05)
    try:
        t0 = time.monotonic()
        with pytest.raises(queue.Empty):
            inbox.get(timeout=0.05)
        waited = time.monotonic() - t0
        assert 0.05 <= waited < 1.0, waited  # within a period or two of the waker, loaded
        threading.Timer(0.3, inbox.put, args=("item",)).start()
        t0 = time.monotonic()
        assert inbox.get(timeout=10.0) == "item"
        assert time.monotonic() - t0 < 5.0  # woken by the put, not by the 10 s timeout
        with pytest.raises(queue.Empty):
            inbox.get_nowait()
    finally:
        inbox.close()


def test_an_addressed_frame_it_does_not_take_is_counted(mesh):
    inbox = NodeInbox(mesh["sim"].addressed_frames(["HIL_ACTUATOR_CONTROLS"], FC))
    try:
        time.sleep(0.5)
        mesh["fc"].publish(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), to=SIM)
        mesh["rec"].publish(mavlink.MAVLink_statustext_message(6, b"hello", 0, 0), to=SIM)
        mesh["fc"].publish(command(2000), to=SIM)
        assert inbox.get(timeout=5.0).time_usec == 2000  # the frames before it were refused
        assert drops_of(mesh["sim"], keys.key(*FC, "HEARTBEAT", SIM)) == {"not_taken": 1}
        statustext = keys.key(*REC, "STATUSTEXT", SIM)  # not its sender
        assert drops_of(mesh["sim"], statustext, inbox) == {"not_taken": 1}
    finally:
        inbox.close()


def test_a_role_the_table_refuses_is_dropped_addressed_too(mesh):
    inbox = NodeInbox(mesh["sim"].addressed_frames(["HIL_ACTUATOR_CONTROLS"], None))
    try:
        time.sleep(0.5)
        mesh["rec"].publish(command(3000), to=SIM)  # rotor commands are the fc's alone
        mesh["fc"].publish(command(4000), to=SIM)
        assert inbox.get(timeout=5.0).time_usec == 4000
        refused = keys.key(*REC, "HIL_ACTUATOR_CONTROLS", SIM)
        assert drops_of(mesh["sim"], refused, inbox) == {"role": 1}
    finally:
        inbox.close()


def test_the_readers_table_keeps_an_addressed_truth_from_the_fc(tmp_path):
    cfg = load_bus_config(make_config_dir(tmp_path), env={}).with_endpoints(listen=(), connect=())
    with Bus(cfg, Codec(*FC)) as bus:  # flying on sensors: no truth for the fc
        with pytest.raises(ValueError, match="readers table"):
            bus.addressed_frames(["TANDEM_SIM_STATE"], SIM)
        with pytest.raises(ValueError, match="readers table"):
            bus.subscribe(["TANDEM_SIM_STATE"], lambda m, k: None, addressed=True)


def test_copies_are_held_then_sent_one_batch_per_name_in_order():
    net = MemoryNetwork()
    fc, rec = net.bus(*FC), net.bus(*REC)
    to_sim: list = []
    heard: list = []
    net.bus(*SIM).subscribe(None, lambda m, k: to_sim.append(m.time_usec), addressed=True)
    rec.subscribe(None, lambda m, k: heard.append((m.get_type(), k)))
    copies = TelemetryCopies(fc, SIM)
    copies.send([command(1)])
    copies.hold([mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)])
    copies.send([command(2)])
    assert to_sim == [1, 2] and heard == []  # the addressee at once, the others not yet
    copies.flush()
    hil, hb = keys.key(*FC, "HIL_ACTUATOR_CONTROLS"), keys.key(*FC, "HEARTBEAT")
    assert heard == [("HIL_ACTUATOR_CONTROLS", hil)] * 2 + [("HEARTBEAT", hb)]
    copies.flush()
    assert len(heard) == 3  # nothing held twice


def test_a_copy_is_the_very_frame_and_refused_back_on_the_addressed_key(mesh):
    """The copies carry the addressed frames' own signatures: a copy put back on the
    addressed key (here by its owner's session itself) is a replay the addressee drops."""
    inbox = NodeInbox(mesh["sim"].addressed_frames(["HIL_ACTUATOR_CONTROLS"], FC))
    copied: list = []
    raw = []
    sub = mesh["rec"].subscribe(["HIL_ACTUATOR_CONTROLS"], lambda m, k: copied.append(m))
    grab = mesh["fc"]._session.declare_subscriber(
        keys.key(*FC, "HIL_ACTUATOR_CONTROLS"), lambda smp: raw.append(smp.payload.to_bytes())
    )
    try:
        time.sleep(0.5)
        copies = TelemetryCopies(mesh["fc"], SIM)
        copies.send([command(5000)])
        assert inbox.get(timeout=5.0).time_usec == 5000
        copies.flush()
        deadline = time.monotonic() + 5.0
        while not (copied and raw) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [m.time_usec for m in copied] == [5000]
        mesh["fc"]._session.put(keys.key(*FC, "HIL_ACTUATOR_CONTROLS", SIM), raw[0])
        with pytest.raises(queue.Empty):
            inbox.get(timeout=0.5)
        drops = mesh["sim"].drops[keys.key(*FC, "HIL_ACTUATOR_CONTROLS", SIM)]
        assert drops == {"replayed": 1}
    finally:
        grab.undeclare()
        sub.close()
        inbox.close()
