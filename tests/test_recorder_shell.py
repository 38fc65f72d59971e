"""tandem-recorder's shell (recorder/node.py) driven batch by batch on the in-memory bus: an
announced flight opens its file and is answered, the simulator's states go into it, the stop
closes it, and the file reads back with what was sent. The real-process recorder tests (kill
-9, restarts, rotation over a real bus) are in test_recorder."""

from __future__ import annotations

import numpy as np

from common.bounds import load_bounds
from common.vehicle import load_vehicle
from ground.rrd_reader import read_recording
from messages import keys
from messages.announce import announcement_text, recording_path_from_text
from messages.dialect import mavlink as mav
from messages.memory_bus import MemoryNetwork
from messages.state import SimStateArrays, encode_sim_state
from messages.statustext import StatustextAssembler, statustext_messages
from messages.vocabulary import SimStatus
from recorder.config import load_recorder_config
from recorder.node import Recorder
from tests.sil import make_config_dir


def state(tick: int) -> SimStateArrays:
    return SimStateArrays(
        time_usec=tick * 10_000,
        tick=tick,
        quad_pos=np.array([[-0.5, 0.0, 2.0], [0.5, 0.0, 2.0]]),
        quad_vel=np.zeros((2, 3)),
        quad_q=np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)),
        quad_rates=np.zeros((2, 3)),
        payload_pos=np.array([0.001 * tick, 0.0, 1.0]),
        payload_vel=np.zeros(3),
        cable_tension=np.full(2, 1.0),
        cable_taut=np.array([True, True]),
        rotor_speed=np.full(8, 400.0),
        sim_status=SimStatus.RUNNING,
    )


def texts_from_recorder(net: MemoryNetwork) -> list[str]:
    """The recorder's STATUSTEXTs so far, reassembled from their chunks."""
    assembler, texts = StatustextAssembler(), []
    for _, m in net.published:
        if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == keys.RECORDER.compid:
            text = assembler.add(m, keys.RECORDER)
            texts += [] if text is None else [text]
    return texts


def test_an_announced_flight_is_one_file_holding_what_was_sent(tmp_path):
    cfg = make_config_dir(tmp_path)
    net = MemoryNetwork()
    bus = net.bus(*keys.RECORDER)
    static = {"vehicle": load_vehicle(cfg), "bounds": load_bounds(cfg), "config_files": {}}
    recorder = Recorder(bus, static, load_recorder_config(cfg), tmp_path / "rec")
    recorder.start()
    bus.subscribe(None, recorder.on_message)
    ground, sim = net.bus(*keys.GROUND_STATION), net.bus(*keys.SIMULATOR)

    for msg in statustext_messages(
        mav.MAV_SEVERITY_INFO, announcement_text("spiral", "mpc", 2.0, 0.0), 1
    ):
        ground.publish(msg)
    recorder.step()
    answered = [
        p
        for t in texts_from_recorder(net)
        if (p := recording_path_from_text(keys.RECORDER.compid, t))
    ]
    assert len(answered) == 1 and answered[0].endswith("-spiral-mpc.rrd")
    for tick in range(5):
        sim.publish(encode_sim_state(state(tick)))
    recorder.step()
    assert recorder.count_in == recorder.count_logged + sum(recorder.drops.values())

    recorder.stop()
    recorder.run()  # stopped: drains, closes the file, returns
    assert recorder.files and recorder.files[0].name == answered[0].rsplit("/", 1)[-1]
    assert any(t.startswith("RECORDED ") for t in texts_from_recorder(net))
    rec = read_recording(recorder.files[0])
    states = rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE")
    assert list(states.fields["tick"]) == [0, 1, 2, 3, 4]
    assert rec.static["flight"]["trajectory"] == "spiral"
    assert recorder.error is None and not recorder.drops
