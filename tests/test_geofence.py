"""The uploaded geofence as PX4 checks it (common/geofence.py), its items on the bus
(messages/fence.py), the fc's store and checks (flight/fence_guard.py) and its mission
transfer of mission_type FENCE (flight/mission_server.py). World x, y, z up, m."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geofence import (
    BREACH_ALTITUDE,
    BREACH_BOUNDARY,
    BREACH_NONE,
    GF_ACTIONS,
    Fence,
    UploadedFence,
    Zone,
)
from flight.commander import Commander
from flight.fence_guard import HOLD, Breach, FenceGuard, describe, take_action
from flight.mission_server import MissionServer
from flight.reference import MissionReference
from messages.dialect import mavlink as mav
from messages.fence import FenceItemError, decode_zones, encode_zones
from messages.vocabulary import Mode

FENCE = mav.MAV_MISSION_TYPE_FENCE
BOX = Fence((-8.8, -8.8, -3.8), (8.8, 8.8, 18.8))
SQUARE = Zone(True, vertices=np.array([[-2, -2], [2, -2], [2, 2], [-2, 2]], float))
HOLE = Zone(False, center=np.array([1.0, 0.0]), radius_m=0.5)


def test_a_point_must_be_in_one_inclusion_zone_out_of_every_hole_and_within_the_limits():
    """As PX4's geofence.cpp: the inclusion zones are a union, the exclusion zones holes in it,
    GF_MAX_HOR_DIST a limit of its own."""
    right = Zone(True, vertices=np.array([[0, -3], [3, -3], [3, 3], [0, 3]], float))
    f = UploadedFence((SQUARE, right))
    assert f.allows([1.0, 1.0, 0.0]) and f.allows([-1.0, 1.0, 0.0]) and f.allows([2.5, 0.0, 0.0])
    assert not f.allows([-3.0, 0.0, 0.0]) and not f.allows([2.5, 3.5, 0.0])  # in neither
    assert not UploadedFence((SQUARE, right, HOLE)).allows([1.0, 0.0, 0.0])  # a hole in both
    near = UploadedFence((SQUARE, right), max_hor_dist_m=2.0)
    assert near.allows([1.5, 0.0, 0.0]) and near.breach([2.5, 0.0, 0.0]) == BREACH_BOUNDARY
    holed = UploadedFence((SQUARE, HOLE))
    assert holed.breach([1.0, 0.2, 0.0]) == BREACH_BOUNDARY
    assert holed.breach([1.0, 0.8, 9.0]) == BREACH_NONE  # zones have no altitude
    assert holed.breach([math.nan, 0.0, 0.0]) == BREACH_BOUNDARY
    limits = UploadedFence(home_m=(0.0, 0.0, 0.5), max_hor_dist_m=1.0, max_ver_dist_m=2.0)
    assert limits.active and not UploadedFence().active
    assert limits.breach([0.9, 0.0, 2.4]) == BREACH_NONE
    assert limits.breach([0.0, 0.0, 2.5]) == BREACH_ALTITUDE  # 2 m above home
    assert limits.breach([0.8, 0.8, 1.0]) == BREACH_BOUNDARY  # 1.13 m from home


def test_a_leg_is_refused_where_it_crosses_a_ceiling_or_a_hole():
    ceiling = UploadedFence(max_ver_dist_m=2.0)
    point = ceiling.first_outside_on_leg([0, 0, 1], [1, 0, 3])
    assert point is not None and point[2] >= 2.0
    assert ceiling.first_outside_on_leg([0, 0, 3], [1, 0, 1]) is None  # coming back down
    holed = UploadedFence((SQUARE, HOLE))
    assert holed.path_error([0, 0, 1], [[0, 1, 1], [1.8, 1, 1]]) == ""
    error = holed.path_error([0, 0, 1], [[0, 1, 1], [1.8, 0, 1]])  # 2nd leg through the hole
    assert error.startswith("leaves the uploaded geofence at")


def test_zones_travel_the_bus_as_local_ned_items():
    items = encode_zones((SQUARE, HOLE), 1, 1)
    assert len(items) == 5 and {i.mission_type for i in items} == {FENCE}
    assert {i.frame for i in items} == {mav.MAV_FRAME_LOCAL_NED}
    assert items[0].x == -20000 and items[0].y == 20000  # north = x, east = -y, m * 1e4
    back = decode_zones(items)
    assert np.allclose(back[0].vertices, SQUARE.vertices) and back[0].inclusion
    assert np.allclose(back[1].center, HOLE.center) and back[1].radius_m == pytest.approx(0.5)
    with pytest.raises(FenceItemError, match="vertex count"):
        decode_zones(items[:3])  # 3 of 4 vertices
    items[4].frame = mav.MAV_FRAME_GLOBAL_INT
    with pytest.raises(FenceItemError, match="frame") as exc:
        decode_zones(items)
    assert exc.value.result == mav.MAV_MISSION_UNSUPPORTED_FRAME


def _guard(action=HOLD) -> FenceGuard:
    guard = FenceGuard(action, 0.0, 0.0, BOX)
    guard.set_home([0.0, 0.0, 0.0])
    return guard


def test_the_fc_refuses_a_fence_that_leaves_the_box_or_home_or_the_flying_payload():
    guard = _guard()
    wide = Zone(True, center=np.array([0.0, 0.0]), radius_m=9.0)
    assert guard.replace((wide,), [], [0, 0, 0], False).startswith("zone 0 leaves the geofence")
    away = Zone(True, center=np.array([5.0, 0.0]), radius_m=1.0)
    assert "does not allow home" in guard.replace((away,), [], [0, 0, 0], False)
    other = Zone(True, center=np.array([-5.0, 0.0]), radius_m=1.0)
    assert guard.replace((away, other), [], [0, 0, 0], False).startswith("no inclusion zone holds")
    assert guard.replace((away, SQUARE), [], [0, 0, 0], False) == ""  # home in one of them
    home_hole = Zone(False, center=np.array([0.0, 0.0]), radius_m=0.1)
    assert "does not allow home" in guard.replace((home_hole,), [], [0, 0, 0], False)
    assert "the payload" in guard.replace((SQUARE, HOLE), [], [1.0, 0.0, 1.0], True)
    assert guard.replace((SQUARE, HOLE), [], [1.0, 0.0, 1.0], False) == ""  # on the ground
    assert guard.fence.zones == (SQUARE, HOLE)
    assert guard.replace((), [], [0, 0, 0], True) == "" and not guard.fence.active  # cleared
    assert _guard(action=0).replace((SQUARE, HOLE), [], [1.0, 0.0, 1.0], True) == ""  # as PX4
    assert guard.set_params(6, 0, 0).startswith("GF_ACTION 6")
    assert guard.set_params(1, -1, 0).startswith("GF_MAX_HOR_DIST")
    assert guard.set_params(1, 3.0, 0) == "" and guard.action == 1


def test_the_fc_checks_targets_missions_and_breaches_once_each():
    guard = _guard()
    assert guard.target_error([0, 0, 1], [0, 0, 30]) == "outside the geofence"  # the box
    assert guard.target_error([0, 0, 1], [1.8, 0, 1]) == ""  # no zones yet
    guard.replace((SQUARE, HOLE), [], [0, 0, 0], False)
    assert guard.target_error([0, 0, 1], [1.8, 0, 1]).startswith("leaves the uploaded")
    assert guard.target_error([0, 0, 1], [0, 1.8, 1]) == ""
    # a mission's cubic path through the hole, its waypoints outside it
    through = MissionReference([0, 5], [[0, 0, 1], [1.8, 0, 1]], [[0, 0, 0], [0, 0, 0]])
    assert guard.mission_error(through).startswith("leaves the uploaded geofence")
    beside = MissionReference([0, 5], [[0, 1, 1], [1.8, 1, 1]], [[0, 0, 0], [0, 0, 0]])
    assert guard.mission_error(beside) == ""
    # in flight: one breach per exit, and only armed
    assert guard.check([0.4, 0, 1], 1.0, True) is None
    breach = guard.check([0.6, 0, 1], 1.2, True)
    assert breach is not None and breach.kind == BREACH_BOUNDARY and breach.action == HOLD
    assert guard.check([0.7, 0, 1], 1.4, True) is None  # still outside: no new breach
    status = guard.status()
    assert (status.breach_status, status.breach_count, status.breach_time) == (1, 1, 1200)
    assert status.breach_type == mav.FENCE_BREACH_BOUNDARY
    assert guard.check([0.4, 0, 1], 1.6, True) is None and guard.status().breach_status == 0
    assert guard.check([0.6, 0, 1], 1.8, False) is None  # disarmed: counted nowhere
    assert describe(breach).startswith("geofence breach: hold (GF_ACTION 2), boundary at")


def _server(accepted_fences: list, refuse: str = ""):
    def on_fence(items):
        if refuse:
            raise ValueError(refuse)
        accepted_fences.append(items)

    return MissionServer(1, 1, lambda m: None, on_fence=on_fence)


def test_the_fc_takes_a_fence_transfer_and_its_clear():
    got: list = []
    server = _server(got)
    items = encode_zones((SQUARE, HOLE), 1, 1)
    for item in items:
        item.pack(mav.MAVLink(None, 255, 240))  # as received: a source system and component
    count = mav.MAVLink_mission_count_message(1, 1, len(items), FENCE)
    count.pack(mav.MAVLink(None, 255, 240))
    requests = server.handle(count, 0.0)  # every item asked for at once (the request window)
    assert [(r.get_type(), r.seq, r.mission_type) for r in requests] == [
        ("MISSION_REQUEST_INT", i, FENCE) for i in range(len(items))
    ]
    for item in items:
        replies = server.handle(item, 0.0)
    assert (replies[0].type, replies[0].mission_type) == (mav.MAV_MISSION_ACCEPTED, FENCE)
    assert len(got[-1]) == 5 and server.stored == []  # the mission is untouched
    listed = mav.MAVLink_mission_request_list_message(1, 1, FENCE)
    listed.pack(mav.MAVLink(None, 255, 240))
    assert server.handle(listed, 0.0)[0].count == 5
    clear = mav.MAVLink_mission_clear_all_message(1, 1, FENCE)
    clear.pack(mav.MAVLink(None, 255, 240))
    assert server.handle(clear, 0.0)[0].type == mav.MAV_MISSION_ACCEPTED and got[-1] == []
    assert server.handle(listed, 0.0)[0].count == 0
    refusing = _server([], refuse="zone 0 does not allow home")
    replies = refusing.handle(count, 0.0)
    for item in items:
        replies = refusing.handle(item, 0.0)
    assert replies[0].type == mav.MAV_MISSION_DENIED and refusing.fence == []
    rally = mav.MAVLink_mission_count_message(1, 1, 1, mav.MAV_MISSION_TYPE_RALLY)
    rally.pack(mav.MAVLink(None, 255, 240))
    assert server.handle(rally, 0.0)[0].type == mav.MAV_MISSION_UNSUPPORTED


@pytest.mark.parametrize(
    "action, mode, armed, motors_off",
    [
        (0, Mode.GOTO, True, False),  # none
        (1, Mode.GOTO, True, False),  # warning: the move goes on
        (2, Mode.HOLD, True, False),  # hold where the payload is
        (3, Mode.GOTO, True, False),  # return: the fc's LAND, a go-to home that disarms
        (4, Mode.STANDBY, False, True),  # terminate: motors off
        (5, Mode.GOTO, True, False),  # land: the same LAND
    ],
)
def test_gf_action_as_px4_defines_it(action, mode, armed, motors_off):
    commander = Commander(0.2)
    commander.arm([0, 0, 0], 0.0)
    commander.goto([1.8, 0, 1], [0, 0, 0], 0.0)
    payload = np.array([0.6, 0.0, 0.4])
    text, off = take_action(Breach(BREACH_BOUNDARY, payload, action), commander, [0, 0, 0],
                            payload, 3.0)  # fmt: skip
    assert (commander.mode, commander.armed, off) == (mode, armed, motors_off)
    assert text.startswith(f"geofence breach: {GF_ACTIONS[action]} (GF_ACTION {action})")
    if action == 2:
        assert np.allclose(commander.reference.sample(0.0)[0], payload)
    if action in (3, 5):
        assert commander.landing and np.allclose(commander.reference.target_m, 0.0)


def test_the_fc_shell_refuses_a_stored_mission_that_leaves_a_later_fence(tmp_path):
    """tandem-fc's node on the in-memory bus: a mission accepted before a fence was uploaded
    is refused at MISSION start (COMMAND_ACK DENIED, the reason in a STATUSTEXT); a bus
    MISSION_CLEAR_ALL (FENCE) lifts it; GF_ACTION 9 is DENIED."""
    import shutil
    from pathlib import Path

    from flight.run import build_flight_node
    from messages import keys
    from messages.memory_bus import MemoryNetwork

    cfg = tmp_path / "config"
    shutil.copytree(Path(__file__).resolve().parent.parent / "config", cfg,
                    ignore=shutil.ignore_patterns("keys"))  # fmt: skip
    net = MemoryNetwork()
    node = build_flight_node(cfg, net.bus(*keys.FLIGHT_CONTROLLER))
    ground = net.bus(*keys.GROUND_STATION)
    node.commander.set_mission(
        MissionReference([0, 5], [[0, 0, 1], [1.8, 0, 1]], [[0, 0, 0], [0, 0, 0]]), 0.0
    )
    for item in encode_zones((SQUARE, HOLE), *keys.FLIGHT_CONTROLLER):
        node.missions.fence.append(item)  # (the transfer itself: test_the_fc_takes_a_fence...)
    node.fence.replace((SQUARE, HOLE), node.missions.fence, [0, 0, 0], False)

    def command(cmd: int, *params: float) -> list:
        start = len(net.published)
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        ground.publish(mav.MAVLink_command_long_message(*keys.FLIGHT_CONTROLLER, cmd, 0, *p))
        node.handle_pending()
        return [m for _, m in net.published[start:]]

    out = command(mav.MAV_CMD_DO_SET_MODE, 1, Mode.MISSION)
    ack = next(m for m in out if m.get_type() == "COMMAND_ACK")
    texts = "".join(m.text for m in out if m.get_type() == "STATUSTEXT")
    assert ack.result == mav.MAV_RESULT_DENIED
    assert texts.startswith("fc: mission refused: leaves the uploaded geofence at")
    ground.publish(mav.MAVLink_mission_clear_all_message(*keys.FLIGHT_CONTROLLER, FENCE))
    node.handle_pending()
    assert not node.fence.fence.active and node.missions.fence == []
    out = command(mav.MAV_CMD_DO_SET_MODE, 1, Mode.MISSION)
    assert next(m for m in out if m.get_type() == "COMMAND_ACK").result == mav.MAV_RESULT_ACCEPTED
    out = command(mav.MAV_CMD_TANDEM_SET_GEOFENCE, 9, 0, 0)
    assert next(m for m in out if m.get_type() == "COMMAND_ACK").result == mav.MAV_RESULT_DENIED
    assert node.fence.action == 2
