"""The flight controller answers standard MAVLink clients (issue 11, item 7), whatever client:
NaN in unused parameters, PX4's DO_SET_MODE, HOLD while disarmed, a repeated go-to target,
COMMAND_INT, the mission download, rate-limited refusal texts."""

from __future__ import annotations

import time

import numpy as np
import pytest

from flight.commander import Commander
from flight.commands import Arm, Disarm, Hold, Refusal, StartMission, decode_command
from flight.mission_server import MissionServer
from flight.reference import GotoReference, MissionReference
from flight.textlimit import RateLimiter
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from messages.mission import encode_waypoints
from messages.vocabulary import Mode
from tests.sil import Node, make_config_dir

NAN, INF = float("nan"), float("inf")
LAWS = {"mpc": None, "lqr": None}


def _long(command, *params):
    p = list(params) + [NAN] * (7 - len(params))
    return mav.MAVLink_command_long_message(1, 1, command, 0, *p)


def _int(command, *params):
    p = list(params) + [NAN] * (4 - len(params))
    return mav.MAVLink_command_int_message(1, 1, 0, command, 0, 0, *p, 0, 0, NAN)


@pytest.mark.parametrize(
    ("msg", "want"),
    [
        (_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), Arm()),  # MAVSDK's arm: NaN elsewhere
        (_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0), Disarm(force=False)),
        (_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, INF), Disarm(force=True)),
        (_long(mav.MAV_CMD_DO_SET_MODE, NAN, Mode.HOLD), Hold()),
        (_long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4), StartMission()),  # PX4 AUTO.MISSION
        (_long(mav.MAV_CMD_DO_SET_MODE, 157, 4, 3), Hold()),  # PX4 AUTO.LOITER
        (_long(mav.MAV_CMD_MISSION_START), StartMission()),
        (_int(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4), StartMission()),  # COMMAND_INT alike
        (_int(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), Arm()),
    ],
)  # fmt: skip
def test_unused_non_finite_parameters_and_px4_modes_are_accepted(msg, want):
    assert decode_command(msg, 1, 1, LAWS) == want


def test_non_finite_parameters_a_command_uses_are_refused():
    for msg in (
        _long(mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN),
        _long(mav.MAV_CMD_DO_SET_MODE, 1, INF),
        _long(mav.MAV_CMD_TANDEM_SET_CONTROLLER, NAN),
    ):
        out = decode_command(msg, 1, 1, LAWS)
        assert isinstance(out, Refusal) and out.result == mav.MAV_RESULT_DENIED
    rtl = decode_command(_long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 5), 1, 1, LAWS)
    assert isinstance(rtl, Refusal) and "4/5" in rtl.text


def test_hold_while_disarmed_clears_a_pending_mission():
    c = Commander(goto_speed_m_s=0.2)
    c.set_mission(MissionReference([0.0, 2.0], np.zeros((2, 3)), np.zeros((2, 3))), 0.0)
    assert c.start_mission(0.0).accepted and c.mission_pending
    verdict = c.hold(np.zeros(3), 0.0)
    assert verdict.accepted and not c.mission_pending and not c.armed
    assert "pending mission cleared" in verdict.text
    c.arm(np.zeros(3), 1.0)
    assert c.mode == Mode.HOLD  # the cleared mission did not start on arming


def test_a_repeated_go_to_target_does_not_restart_the_move():
    c = Commander(goto_speed_m_s=0.2)
    c.arm(np.zeros(3), 0.0)
    assert c.goto([0.3, 0.0, 0.0], np.zeros(3), 0.0).accepted
    ref, start = c.reference, c.reference_start_s
    for k in range(1, 20):  # a 20 Hz stream of the same target (float32 on the wire)
        verdict = c.goto(np.float32([0.3, 0.0, 0.0]), np.zeros(3), k * 0.05)
        assert verdict.accepted and verdict.unchanged
    assert c.reference is ref and c.reference_start_s == start
    assert c.reference_sample(0.0)(1.0)[0][0] > 0.02  # the move got somewhere
    assert not c.goto([0.3, 0.1, 0.0], np.zeros(3), 1.0).unchanged  # a new target
    assert isinstance(c.reference, GotoReference) and c.reference_start_s == 1.0


def test_rate_limiter_allows_each_text_once_per_interval():
    limit = RateLimiter(2.0)
    assert limit.allow("a", 10.0) and not limit.allow("a", 11.9) and limit.allow("b", 11.9)
    assert limit.allow("a", 12.0) and not limit.allow("a", 13.0)
    with pytest.raises(ValueError):
        RateLimiter(0.0)


def test_the_stored_mission_can_be_downloaded():
    accepted = []
    server = MissionServer(1, 1, accepted.append)
    items = encode_waypoints([0.0, 2.0], [[0, 0, 0], [0.3, 0, 0]], np.zeros((2, 3)), 1, 1)
    ground = mav.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(msg):
        return [mav.MAVLink(None).decode(bytearray(r.pack(mav.MAVLink(None, 1, 1))))
                for r in server.handle(mav.MAVLink(None).decode(bytearray(msg.pack(ground))), 0.0)]  # fmt: skip

    (count,) = send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.count == 0  # nothing stored yet
    send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    send(items[0])
    (ack,) = send(items[1])
    assert ack.type == mav.MAV_MISSION_ACCEPTED and accepted
    (count,) = send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert (count.count, count.target_system, count.target_component) == (2, 255, 190)
    for i, item in enumerate(items):
        (back,) = send(mav.MAVLink_mission_request_int_message(1, 1, i, 0))
        assert (back.seq, back.x, back.y, back.z, back.param1, back.command) == (
            item.seq, item.x, item.y, item.z, item.param1, item.command,
        )  # fmt: skip
    (bad,) = send(mav.MAVLink_mission_request_int_message(1, 1, 5, 0))
    assert bad.get_type() == "MISSION_ACK" and bad.type == mav.MAV_MISSION_INVALID_SEQUENCE
    (fence,) = send(mav.MAVLink_mission_request_list_message(1, 1, 1))
    assert fence.count == 0


@pytest.mark.slow
def test_the_fc_process_answers_command_int_and_the_mission_list_and_limits_refusal_texts(
    tmp_path,
):
    """A real tandem-fc (no simulator needed for these answers) on a private bus."""
    cfg = make_config_dir(tmp_path)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
    bus = Bus(load_bus_config(cfg, node=None, env={}), Codec(*keys.GROUND_STATION))
    got: list = []
    bus.subscribe(["HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "MISSION_COUNT"],
                  lambda m, k: got.append(m), sender=keys.FLIGHT_CONTROLLER)  # fmt: skip

    def wait(pred, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.05)
        return False

    def of(name):
        return [m for m in list(got) if m.get_type() == name]

    try:
        assert wait(lambda: of("HEARTBEAT"), 90.0), fc.log()
        for _ in range(30):  # a client retrying a refused mode
            bus.publish(_long(mav.MAV_CMD_DO_SET_MODE, 1, 9))
        bus.publish(_int(mav.MAV_CMD_DO_SET_MODE, 1, 4, 3))  # HOLD, disarmed: accepted
        bus.publish(mav.MAVLink_mission_request_list_message(1, 1, 0))
        assert wait(lambda: len(of("COMMAND_ACK")) >= 31 and of("MISSION_COUNT"), 10.0), fc.log()
        acks = of("COMMAND_ACK")  # COMMAND_INT may overtake (order holds per key only)
        results = sorted(a.result for a in acks)
        assert results == [mav.MAV_RESULT_ACCEPTED] + [mav.MAV_RESULT_DENIED] * 30
        assert {(a.target_system, a.target_component) for a in acks} == {tuple(keys.GROUND_STATION)}
        assert of("MISSION_COUNT")[0].count == 0
        time.sleep(0.3)
        refusals = [t for t in of("STATUSTEXT") if "mode 9" in t.text]
        assert len(refusals) == 1  # 30 refusals, one text
    finally:
        bus.close()
        assert fc.stop() == 0
