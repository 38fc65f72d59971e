"""The one-shot operations (ground/operations.py) and the status lines (ground/status.py) on
an in-memory bus: a simulator and an fc that answer as the nodes do (the real-process runs of
the same commands are tests/test_operations.py's)."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from ground import operations, status
from ground.flight import EXIT_OK, EXIT_REFUSED
from ground.link import GroundLink
from messages import keys
from messages.dialect import mavlink as mav
from messages.frames import zup_to_ned
from messages.memory_bus import MemoryNetwork
from messages.vocabulary import Failsafe, Mode


def vehicle(sim_result=mav.MAV_RESULT_ACCEPTED, armed=False):
    """A ground session (bus and link) beside a simulator and an fc that acknowledge every
    command (the simulator with ``sim_result``), the fc's heartbeat heard (``armed``)."""
    net = MemoryNetwork()
    ground, sim, fc = (net.bus(*ident) for ident in
                       (keys.GROUND_STATION, keys.SIMULATOR, keys.FLIGHT_CONTROLLER))  # fmt: skip
    for bus, result in ((sim, sim_result), (fc, mav.MAV_RESULT_ACCEPTED)):

        def answer(msg, key, bus=bus, result=result):
            ack = mav.MAVLink_command_ack_message(msg.command, result, 0, 0, *keys.GROUND_STATION)
            bus.publish(ack)

        bus.subscribe(["COMMAND_LONG"], answer)
    link = GroundLink(ground, send_heartbeat=False)
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base |= mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    fc.publish(mav.MAVLink_heartbeat_message(2, 12, base, Mode.HOLD, 4, 3))
    return net, SimpleNamespace(bus=ground, link=link)


def test_reset_asks_the_simulator_then_the_fc():
    net, s = vehicle()
    said: list[str] = []
    assert operations.reset(s, 1.0, said.append) == EXIT_OK and not said
    sent = [(m.get_srcComponent(), m.target_component) for _, m in net.published
            if m.get_type() == "COMMAND_LONG"]  # fmt: skip
    ground = keys.GROUND_STATION.compid
    assert sent == [(ground, keys.SIMULATOR.compid), (ground, keys.FLIGHT_CONTROLLER.compid)]


def test_a_reset_the_simulator_refuses_is_exit_1_and_says_so():
    net, s = vehicle(sim_result=mav.MAV_RESULT_DENIED)
    said: list[str] = []
    assert operations.reset(s, 1.0, said.append) == EXIT_REFUSED
    assert said == [f"refused by tandem-sim: {mav.MAV_RESULT_DENIED}"]
    to_fc = [m for _, m in net.published if m.get_type() == "COMMAND_LONG"
             and m.target_component == keys.FLIGHT_CONTROLLER.compid]  # fmt: skip
    assert to_fc == []  # the fc is not reset when the simulator refused


def test_goto_refuses_a_disarmed_vehicle_and_sends_an_armed_one_its_target():
    _, s = vehicle(armed=False)
    said: list[str] = []
    target = np.array([0.5, 0.0, 1.0])
    assert operations.goto(s, target, None, False, 1.0, said.append) == EXIT_REFUSED
    assert said == ["refused: the vehicle is disarmed (tandem-gcs arm first)"]
    net, s = vehicle(armed=True)
    assert operations.goto(s, target, None, False, 1.0, said.append) == EXIT_OK
    (sp,) = [m for _, m in net.published if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sp.type_mask == 0b110111111000 and sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    assert np.allclose([sp.x, sp.y, sp.z], zup_to_ned(target))


def test_arm_and_hold_are_acknowledged_commands():
    net, s = vehicle()
    assert operations.arm(s.link) == EXIT_OK and operations.hold(s.link) == EXIT_OK
    sent = [m for _, m in net.published if m.get_type() == "COMMAND_LONG"]
    assert [m.command for m in sent] == [mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE]
    assert sent[1].param2 == Mode.HOLD


def test_the_status_lines_name_the_mode_and_the_silent_nodes():
    _, s = vehicle(armed=True)
    text = status.status_text(s.link)
    assert "fc: mode HOLD, armed" in text
    assert "  sim down: no heartbeat heard by this session" in text
    assert status.failsafe_text(int(Failsafe.GCS_LOST), mission=False) == "none"
    assert status.drops_text({}) == "drops: none reported"
    assert status.drops_text({("fc", "K", "late"): 3}) == "drops: fc K late: 3"


def test_a_flight_started_before_the_sims_first_heartbeat_is_not_a_lost_sim():
    """A new session can start a flight before the simulator's first 1 Hz heartbeat reaches
    it; `fly` called that "tandem-sim lost: no heartbeat for 3 s" 0.25 s after the start
    (CI, test_rows_equal_single_fly_runs_from_the_rows_alone). Lost means silent for
    NODE_LOST_S, counted from when the session began to listen."""
    from ground.flight import NODE_LOST_S, NoLink, _follow
    from ground.summary import FlightWindow

    _, s = vehicle()  # the fc's heartbeat heard, the simulator's not yet
    done = threading.Event()
    threading.Timer(0.6, done.set).start()  # the flight ends 0.6 s later
    _follow(s.link, done, FlightWindow(), limit_s=10.0)  # no NoLink
    assert not s.link.alive("sim")

    _, s = vehicle()
    s.link._listening_since -= NODE_LOST_S + 1.0  # this session has listened 4 s: no sim
    with pytest.raises(NoLink, match="tandem-sim lost: no heartbeat for 3 s"):
        _follow(s.link, threading.Event(), FlightWindow(), limit_s=10.0)


def _refusing_fc(reason: str | None, after_s: float):
    """A ground session beside an fc that answers a MISSION_COUNT with MISSION_ACK DENIED and
    says ``reason`` (None: nothing) ``after_s`` later, as a STATUSTEXT on its own key."""
    from messages.statustext import statustext_messages

    net, s = vehicle()
    fc = net.bus(*keys.FLIGHT_CONTROLLER)

    def refuse(msg, key):
        fc.publish(mav.MAVLink_mission_ack_message(*keys.GROUND_STATION, mav.MAV_MISSION_DENIED, 0))
        if reason is not None:
            texts = statustext_messages(
                mav.MAV_SEVERITY_WARNING, f"fc: mission refused: {reason}", 1
            )
            threading.Timer(after_s, lambda: [fc.publish(t) for t in texts]).start()

    fc.subscribe(["MISSION_COUNT"], refuse)
    return s


def test_a_refused_mission_names_the_fcs_reason_that_comes_after_its_ack():
    from ground.flight import Refused, _upload

    s = _refusing_fc("leaves the uploaded geofence at [0.25, 0.5, 0.61] m", after_s=0.3)
    times, pos, vel = np.array([0.0, 1.0]), np.zeros((2, 3)), np.zeros((2, 3))
    with pytest.raises(Refused) as refused:
        _upload(s.link, times, pos, vel, 1.0, lambda text: None)
    assert str(refused.value) == (
        "mission refused (DENIED): leaves the uploaded geofence at [0.25, 0.5, 0.61] m"
    )


def test_a_refused_mission_without_a_reason_says_so(monkeypatch):
    from ground import flight

    monkeypatch.setattr(flight, "REFUSAL_TEXT_WAIT_S", 0.2)
    s = _refusing_fc(None, after_s=0.0)
    times, pos, vel = np.array([0.0, 1.0]), np.zeros((2, 3)), np.zeros((2, 3))
    with pytest.raises(
        flight.Refused, match=r"^mission refused: DENIED \(the fc gave no reason\)$"
    ):
        flight._upload(s.link, times, pos, vel, 1.0, lambda text: None)
