"""tandem-mavlink's shell (bridge/node.py) driven turn by turn: the bus side on the in-memory
bus, the client side over real UDP sockets on loopback, one ``MavlinkBridge.step()`` at a
time; and the vehicle core it calls (bridge/vehicle.py) over a recording port, with no bus.
The real-process client tests (pymavlink, MAVSDK, MAVProxy) are in test_bridge_clients."""

from __future__ import annotations

import dataclasses
import socket
import time

import numpy as np
import pytest

from bridge import auto_modes, datalink, px4, telemetry
from bridge.bus_view import BusView
from bridge.config import load_settings
from bridge.geo import HomeProjection
from bridge.mission_plan import TimedPlan
from bridge.node import MavlinkBridge
from bridge.vehicle import Vehicle
from bridge.vehicle_params import Tunables, vehicle_params
from messages import keys
from messages.config import free_local_ports
from messages.dialect import mavlink as mav
from messages.frames import zup_to_ned
from messages.memory_bus import MemoryNetwork
from messages.state import SimStateArrays, encode_sim_state
from messages.vocabulary import Mode, SimStatus
from tests.sil import ROOT

PAYLOAD_ZUP_M = np.array([0.3, -0.2, 1.1])


class UdpClient:
    """A ground station socket on loopback: sends MAVLink 2 frames as 255/190, parses what the
    bridge sends to it."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.encoder = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mav.MAVLink(None)
        self.received: list = []

    def send(self, msg, bridge_port: int) -> None:
        self.sock.sendto(msg.pack(self.encoder), ("127.0.0.1", bridge_port))

    def poll(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            self.received += self.parser.parse_buffer(data) or []

    def of(self, name: str, cond=lambda m: True) -> list:
        return [m for m in self.received if m.get_type() == name and cond(m)]


@pytest.fixture
def shell():
    """A bridge on a memory bus with the fc's and the simulator's sessions beside it, and a
    UDP client where the GCS link sends; the fc answers every COMMAND_LONG with the result
    in ``fc_answer`` (a one-item list the test may change); ``sim`` publishes states."""
    gcs_port, api_port, client_port = free_local_ports(3)
    settings = load_settings(
        ROOT / "config",
        gcs_port=gcs_port,
        gcs_remote=f"127.0.0.1:{client_port}",
        api_port=api_port,
        api_remote="",
    )
    net = MemoryNetwork()
    bridge = MavlinkBridge(settings, net.bus(*keys.MAVLINK_BRIDGE))
    client = UdpClient(client_port)
    bridge.open_links()
    fc, sim = net.bus(*keys.FLIGHT_CONTROLLER), net.bus(*keys.SIMULATOR)
    fc_answer = [mav.MAV_RESULT_ACCEPTED]
    fc_heard: list = []

    def answer(msg, _key) -> None:
        if (msg.target_system, msg.target_component) != tuple(keys.FLIGHT_CONTROLLER):
            return
        fc_heard.append(msg)
        fc.publish(
            mav.MAVLink_command_ack_message(
                msg.command, fc_answer[0], 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    fc.subscribe(["COMMAND_LONG"], answer)
    sim.publish(encode_sim_state(hover_state()))
    fc.publish(
        mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC, 0, Mode.HOLD, 0, 3
        )
    )
    try:
        yield bridge, client, gcs_port, fc_answer, fc_heard, sim
    finally:
        bridge.close()
        client.sock.close()


def hover_state(time_usec: int = 2_000_000) -> SimStateArrays:
    """A simulator state with the payload at PAYLOAD_ZUP_M, level quads 1 m above it."""
    quad_pos = PAYLOAD_ZUP_M + np.array([[-0.5, 0.0, 1.0], [0.5, 0.0, 1.0]])
    return SimStateArrays(
        time_usec=time_usec,
        tick=10,
        quad_pos=quad_pos,
        quad_vel=np.zeros((2, 3)),
        quad_q=np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)),
        quad_rates=np.zeros((2, 3)),
        payload_pos=PAYLOAD_ZUP_M,
        payload_vel=np.zeros(3),
        cable_tension=np.full(2, 1.0),
        cable_taut=np.array([True, True]),
        rotor_speed=np.full(8, 400.0),
        sim_status=SimStatus.WAITING,
    )


def turn_until(bridge, client, done, timeout_s: float = 3.0) -> None:
    """Step the bridge and read the client until ``done()`` or the timeout (a failure)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        bridge.step(timeout_s=0.005)
        client.poll()
        if done():
            return
    pytest.fail("the bridge did not answer in time")


def test_one_state_on_the_bus_becomes_a_client_position_and_mode(shell):
    bridge, client, *_ = shell
    turn_until(
        bridge,
        client,
        lambda: client.of("LOCAL_POSITION_NED") and client.of("HEARTBEAT"),
    )
    pos = client.of("LOCAL_POSITION_NED")[0]
    assert [pos.x, pos.y, pos.z] == pytest.approx(zup_to_ned(PAYLOAD_ZUP_M), abs=1e-6)
    assert pos.time_boot_ms == 2000
    hb = client.of("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == tuple(keys.FLIGHT_CONTROLLER)
    assert hb.custom_mode == px4.LOITER.custom_mode  # tandem HOLD reports AUTO.LOITER
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # one state, one position: the stream does not repeat a state it already sent
    turn_until(bridge, client, lambda: len(client.of("HEARTBEAT")) >= 2)
    assert len(client.of("LOCAL_POSITION_NED")) == 1


@pytest.mark.parametrize(
    "fc_result", [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED], ids=["accepted", "denied"]
)
def test_a_client_arm_goes_to_the_fc_and_its_answer_comes_back(shell, fc_result):
    bridge, client, gcs_port, fc_answer, fc_heard, _ = shell
    fc_answer[0] = fc_result
    arm = mav.MAVLink_command_long_message(
        *keys.FLIGHT_CONTROLLER, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    client.send(arm, gcs_port)
    turn_until(bridge, client, lambda: client.of("COMMAND_ACK"))
    ack = client.of("COMMAND_ACK")[0]
    assert (ack.command, ack.result) == (mav.MAV_CMD_COMPONENT_ARM_DISARM, fc_result)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert [(m.command, m.param1) for m in fc_heard] == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)]


def test_a_mission_selected_disarmed_starts_on_arming_and_a_state_reaches_its_item(shell):
    bridge, client, gcs_port, _, _, sim = shell
    turn_until(bridge, client, lambda: client.of("HEARTBEAT"))  # the fc and a state heard
    plan = TimedPlan(
        times_s=np.array([0.0, 4.0]),
        positions_m=np.array([PAYLOAD_ZUP_M, PAYLOAD_ZUP_M + [1.0, 0.0, 0.0]]),
        velocities_m_s=np.zeros((2, 3)),
        item_time_s={0: 1.0, 1: 4.0},
        item_position_m={0: PAYLOAD_ZUP_M, 1: PAYLOAD_ZUP_M + [1.0, 0.0, 0.0]},
        radius_m={0: 0.2, 1: 0.2},
    )
    bridge.vehicle.life.mission_started(plan, 2, 0, now_s=2.0)  # the fc took it while disarmed
    arm = mav.MAVLink_command_long_message(
        *keys.FLIGHT_CONTROLLER, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    client.send(arm, gcs_port)
    turn_until(bridge, client, lambda: client.of("COMMAND_ACK"))
    run = bridge.vehicle.life.running
    assert run is not None and run.t0_s == pytest.approx(2.0)  # started on arming, at the state
    sim.publish(encode_sim_state(hover_state(time_usec=2_500_000)))  # 0.5 s in: not yet due
    sim.publish(encode_sim_state(hover_state(time_usec=3_200_000)))  # 1.2 s in, at item 0
    turn_until(bridge, client, lambda: client.of("MISSION_ITEM_REACHED"))
    assert [m.seq for m in client.of("MISSION_ITEM_REACHED")] == [0]
    assert run.progress.current_seq == 1 and not run.paused


# ---------------------------------------------------------------- the vehicle, without a bus
class RecordingPort:
    """bridge.vehicle.Port recording what the vehicle sends; the clock is ``now_s``."""

    def __init__(self) -> None:
        self.now_s = 10.0
        self.published: list = []
        self.broadcasts: list = []
        self.sent: list = []
        self.texts: list[str] = []
        self.fc: list = []  # (command, params, on_result)

    def publish(self, msg) -> None:
        self.published.append(msg)

    def broadcast(self, msg) -> None:
        self.broadcasts.append(msg)

    def send_to(self, link, addr, msg) -> None:
        self.sent.append((link, addr, msg))

    def text(self, severity, text, link=None, addr=None, key=None) -> None:
        self.texts.append(text)

    def to_fc(self, command, params, on_result) -> None:
        self.fc.append((command, params, on_result))

    def now(self) -> float:
        return self.now_s


def _from(msg, src: tuple[int, int]):
    """``msg`` as received from ``src`` (packed and parsed: source ids set)."""
    return mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1]).parse_buffer(
        msg.pack(mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))
    )[0]


@pytest.fixture
def vehicle():
    """A Vehicle over a RecordingPort, with a live state of the payload at PAYLOAD_ZUP_M."""
    settings = load_settings(ROOT / "config")
    cfg = settings.mavlink
    home = HomeProjection(cfg.home.latitude_deg, cfg.home.longitude_deg, cfg.home.altitude_amsl_m)
    seen = BusView(on_estimate=False, stale_s=1.0, fc_lost_s=cfg.timeouts.fc_lost_s)
    tune = Tunables.of(settings)
    port = RecordingPort()
    v = Vehicle(
        port, home, seen, tune, vehicle_params(settings, tune, 1),
        end_slack_s=0.4, max_items=cfg.mission.max_items, offboard_timeout_s=0.5,
    )  # fmt: skip
    seen.sim_state(hover_state(), port.now_s)
    return v, port


def test_a_client_mission_is_planned_uploaded_to_the_fc_and_selected(vehicle):
    v, port = vehicle
    answers: list = []
    v.start_mission(0, lambda result, text="": answers.append((result, text)))
    assert answers == [(mav.MAV_RESULT_DENIED, "no mission uploaded")]
    client, peer = (255, 190), ("link", ("127.0.0.1", 14550))
    count = mav.MAVLink_mission_count_message(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert v.missions.handle(_from(count, client), peer, port.now_s)  # asks for item 0
    lat, lon = round(v.home.lat0_deg * 1e7), round(v.home.lon0_deg * 1e7)
    item = mav.MAVLink_mission_item_int_message(
        1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
        0, 0.2, 0, float("nan"), lat, lon, 1.5, mav.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip
    [(_, ack)] = v.missions.handle(_from(item, client), peer, port.now_s)
    assert ack.type == mav.MAV_MISSION_ACCEPTED and len(v.missions.items) == 1
    answers.clear()
    v.start_mission(0, lambda result, text="": answers.append((result, text)))
    [fc_count] = port.published
    assert fc_count.get_type() == "MISSION_COUNT" and fc_count.count >= 2  # timed waypoints
    for seq in range(fc_count.count):
        request = mav.MAVLink_mission_request_int_message(*keys.MAVLINK_BRIDGE, seq, 0)
        v.fc_mission_reply(_from(request, tuple(keys.FLIGHT_CONTROLLER)))
    assert [m.seq for m in port.published[1:]] == list(range(fc_count.count))
    assert not port.fc and not answers  # the fc has not acknowledged the upload yet
    fc_ack = mav.MAVLink_mission_ack_message(*keys.MAVLINK_BRIDGE, mav.MAV_MISSION_ACCEPTED, 0)
    v.fc_mission_reply(_from(fc_ack, tuple(keys.FLIGHT_CONTROLLER)))
    [(command, params, on_result)] = port.fc
    assert command == mav.MAV_CMD_DO_SET_MODE and params[1] == Mode.MISSION
    on_result(mav.MAV_RESULT_ACCEPTED)
    assert answers == [(mav.MAV_RESULT_ACCEPTED, "")]
    assert v.life.running is not None and v.upload is None
    assert port.broadcasts[-1].get_type() == "MISSION_CURRENT"


def test_a_goto_outside_the_box_is_refused_and_offboard_ends_when_setpoints_stop(vehicle):
    v, port = vehicle
    answers: list = []
    v.goto(np.array([0.0, 0.0, 99.0]), lambda result, text="": answers.append((result, text)))
    assert answers[0][0] == mav.MAV_RESULT_DENIED and "geofence" in answers[0][1]
    assert not port.published
    v.start_offboard(lambda result, text="": answers.append((result, text)))
    assert answers[1] == (
        mav.MAV_RESULT_TEMPORARILY_REJECTED,
        "OFFBOARD needs a setpoint stream first",
    )
    ned = zup_to_ned(PAYLOAD_ZUP_M + [0.2, 0.0, 0.0])
    setpoint = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, *ned, 0, 0, 0, 0, 0, 0, 0, 0
    )
    v.setpoint(setpoint, None, None)
    assert not port.published  # held: not in OFFBOARD
    v.start_offboard(lambda result, text="": answers.append((result, text)))
    assert answers[2] == (mav.MAV_RESULT_ACCEPTED, "") and v.life.offboard
    [target] = port.published
    assert [target.x, target.y, target.z] == pytest.approx(ned)
    port.now_s += 0.4
    v.check_offboard(port.now_s)
    assert v.life.offboard and not port.fc  # within COM_OF_LOSS_T
    port.now_s += 0.2
    v.check_offboard(port.now_s)
    assert not v.life.offboard and port.texts[-1] == "offboard setpoints lost: AUTO.LOITER"
    [(command, params, _)] = port.fc
    assert command == mav.MAV_CMD_DO_SET_MODE and params[1] == Mode.HOLD


def test_a_silent_ground_station_returns_an_armed_vehicle_as_nav_dll_act_says(vehicle):
    v, port = vehicle
    v.datalink_lost()  # disarmed: nothing but the text
    assert port.texts[-1] == "GCS link lost: no action (NAV_DLL_ACT 0)" and not port.published
    v.tune.dll_action = datalink.RETURN
    v.fc_report(True, Mode.HOLD)
    v.datalink_lost()
    assert port.texts[-1] == "GCS link lost: AUTO.RTL (NAV_DLL_ACT 2)"
    [climb] = port.published  # first up to RTL_RETURN_ALT above home (the parked payload)
    assert [climb.x, climb.y] == pytest.approx(zup_to_ned(PAYLOAD_ZUP_M)[:2])
    assert -climb.z == pytest.approx(PAYLOAD_ZUP_M[2] + v.tune.rtl_alt_m)
    assert v.life.reported_mode() == px4.RTL


def test_home_is_the_parked_start_pose_off_the_origin_as_the_fcs(vehicle):
    """A start pose off the world origin (a campaign's, a moved sim.toml [initial]): the
    bridge measures GF_MAX_HOR/VER_DIST from it, as the fc's fence guard does (it took the
    origin: it refused go-tos the fc would fly and passed ones the fc refused), returns and
    takes off above it, and reports it as HOME_POSITION."""
    v, port = vehicle
    start = np.array([1.5, 0.0, 0.5])
    v.seen.sim_state(dataclasses.replace(hover_state(), payload_pos=start), port.now_s)
    running = dataclasses.replace(hover_state(2_200_000), sim_status=SimStatus.RUNNING)
    v.seen.sim_state(running, port.now_s)  # a flying state does not move home
    assert v.seen.home_m == pytest.approx(start)
    v.tune.fence = dataclasses.replace(v.tune.fence, max_hor_dist_m=1.0, max_ver_dist_m=1.0)
    assert v.outside(np.array([2.2, 0.0, 1.0])) == ""  # 0.7 m from home, 0.5 m above it
    assert "geofence" in v.outside(np.array([0.2, 0.0, 1.2]))  # 1.3 m from home
    assert "geofence" in v.outside(np.array([1.5, 0.0, 1.6]))  # 1.1 m above home
    rtl = auto_modes.return_to_launch(running.payload_pos, 2.0, v.seen.home_m)
    assert rtl.targets[-1] == pytest.approx([1.5, 0.0, 2.5])  # over home, 2 m above it
    assert auto_modes.takeoff(running.payload_pos, 1.0, v.seen.home_m).targets[0][2] == 1.5
    home = telemetry.home_position(v.home, v.seen.home_m)
    assert (home.x, home.y, home.z) == pytest.approx(zup_to_ned(start))
    assert home.altitude == round((v.home.alt0_m + 0.5) * 1000)
    assert v.home.to_local(home.latitude * 1e-7, home.longitude * 1e-7) == pytest.approx(
        (1.5, 0.0), abs=0.02
    )
