"""tandem-mavlink's pure translators, without a bus or sockets."""

from __future__ import annotations

import math
import shutil
import struct

import numpy as np
import pytest

from bridge import auto_modes, commands, datalink, ftp, pings, px4, telemetry, udp_signing
from bridge.config import load_settings, parse_allow
from bridge.geo import EARTH_RADIUS_M, HomeProjection
from bridge.links import Admission
from bridge.mission_plan import (
    Item,
    MissionProgress,
    PlanError,
    PlanLimits,
    build_plan,
    validate,
)
from bridge.mission_protocol import ClientMissions, FcUpload
from bridge.params import (
    INT32,
    REAL32,
    Param,
    ParamTable,
    int32_to_wire,
    param_id,
    wire_to_int32,
)
from common.config import ConfigError
from common.geofence import Fence as Box
from flight.mission_server import MissionServer
from messages.dialect import mavlink as mav
from messages.mission import encode_waypoints
from messages.state import SimStateArrays
from messages.vocabulary import Mode
from tests.sil import ROOT

HOME = HomeProjection(47.397742, 8.545594, 488.0)
ORIGIN_M = np.zeros(3)  # the start pose at the local origin (the default sim.toml)
LIMITS = PlanLimits(
    fence=Box((-8.8, -8.8, -3.8), (8.8, 8.8, 18.8)),
    payload_x_min_m=-0.5,
    max_speed_m_s=0.5,
    max_accel_m_s2=0.2,
    min_leg_s=2.0,
    acceptance_radius_m=0.2,
)
NAN = float("nan")


def _parse(msg, src=(255, 190)):
    """Encode with a sender and decode again, as a client's message arrives."""
    sender = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mav.MAVLink(None).decode(bytearray(msg.pack(sender)))


def _global_item(seq, north, east, up, command=mav.MAV_CMD_NAV_WAYPOINT, p1=0.0, p2=0.0):
    lat, lon = HOME.to_global(north, east)
    return Item(
        seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, int(seq == 0), 1, p1, p2, 0.0, NAN,
        round(lat * 1e7), round(lon * 1e7), up,
    )  # fmt: skip


# ----------------------------------------------------------------------------- px4 modes
def test_px4_custom_mode_encoding_matches_px4_and_pymavlink():
    from pymavlink import mavutil

    assert px4.LOITER.custom_mode == (3 << 24) | (4 << 16)
    assert px4.MISSION.custom_mode == (4 << 24) | (4 << 16)
    assert px4.OFFBOARD.custom_mode == 6 << 16
    for mode, name in (
        (px4.LOITER, "LOITER"),
        (px4.MISSION, "MISSION"),
        (px4.OFFBOARD, "OFFBOARD"),
    ):
        assert mavutil.interpret_px4_mode(0, mode.custom_mode) == name
        assert px4.Px4Mode.from_custom_mode(mode.custom_mode) == mode


def test_do_set_mode_requests_and_reported_modes():
    assert px4.requested_mode(1, 4, 4) == px4.MISSION
    assert px4.requested_mode(1, 4, 3) == px4.LOITER
    assert px4.requested_mode(1 | 128, 6, 0) == px4.OFFBOARD
    assert px4.requested_mode(0, 4, 4) is None  # no custom-mode flag
    assert px4.requested_mode(1, 4.5, 4) is None
    assert px4.reported_mode(Mode.HOLD, True, False, False) == px4.LOITER
    assert px4.reported_mode(Mode.MISSION, True, False, False) == px4.MISSION
    assert px4.reported_mode(Mode.GOTO, True, True, False) == px4.OFFBOARD
    assert px4.reported_mode(Mode.GOTO, True, False, False) == px4.LOITER  # reposition
    assert px4.reported_mode(Mode.STANDBY, False, False, True) == px4.MISSION
    assert px4.reported_mode(Mode.STANDBY, False, True, False) == px4.LOITER
    assert px4.reported_mode(Mode.GOTO, True, False, False, landing=True) == px4.LAND
    assert px4.reported_mode(Mode.STANDBY, False, False, False, landing=True) == px4.LOITER
    assert px4.base_mode(px4.LOITER, True) & px4.FLAG_SAFETY_ARMED
    assert not px4.base_mode(px4.LOITER, False) & px4.FLAG_SAFETY_ARMED


# ----------------------------------------------------------------------------- geo
def test_projection_round_trip_and_scale():
    for north, east in ((0.0, 0.0), (3.0, -4.0), (-1500.0, 2500.0)):
        lat, lon = HOME.to_global(north, east)
        n2, e2 = HOME.to_local(lat, lon)
        assert abs(n2 - north) < 1e-6 and abs(e2 - east) < 1e-6
    lat, _ = HOME.to_global(1.0, 0.0)  # 1 m north = 1 / R rad of latitude
    assert lat - HOME.lat0_deg == pytest.approx(math.degrees(1.0 / EARTH_RADIUS_M), rel=1e-9)
    _, lon = HOME.to_global(0.0, 1.0)
    expected = math.degrees(1.0 / (EARTH_RADIUS_M * math.cos(math.radians(HOME.lat0_deg))))
    assert lon - HOME.lon0_deg == pytest.approx(expected, rel=1e-6)


# ----------------------------------------------------------------------------- telemetry
TRIM_TILT_RAD = math.radians(8.7462)


def _state(payload=(1.0, 2.0, 3.0), vel=(0.1, 0.2, -0.3), psi=0.3, theta=TRIM_TILT_RAD):
    def q(phi_, th, ps):  # ZYX Euler -> scalar-first quaternion
        cr, sr, cp, sp = math.cos(phi_ / 2), math.sin(phi_ / 2), math.cos(th / 2), math.sin(th / 2)
        cy, sy = math.cos(ps / 2), math.sin(ps / 2)
        return [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]

    return SimStateArrays(
        time_usec=12_345_000, tick=3,
        quad_pos=np.zeros((2, 3)), quad_vel=np.zeros((2, 3)),
        quad_q=np.array([q(0, -theta, psi), q(0, theta, psi)]),
        quad_rates=np.array([[0.1, 0.2, 0.3], [0.1, 0.0, 0.1]]),
        payload_pos=np.array(payload), payload_vel=np.array(vel),
        cable_tension=np.ones(2), cable_taut=np.array([True, True]),
        rotor_speed=np.full(8, 449.0), sim_status=mav.TANDEM_SIM_STATUS_RUNNING,
    )  # fmt: skip


def test_formation_telemetry_is_ned_frd():
    pose = telemetry.formation_pose(_state())
    lp = telemetry.local_position_ned(pose)
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -2.0, -3.0))
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.1, -0.2, 0.3))
    att = telemetry.attitude(pose)
    # the quads tilt +-8.7 deg outward in pitch: the formation is level, its yaw flips sign
    assert att.roll == pytest.approx(0.0, abs=1e-9) and att.pitch == pytest.approx(0.0, abs=1e-9)
    assert att.yaw == pytest.approx(-0.3)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.1, -0.1, -0.2))
    aq = telemetry.attitude_quaternion(pose)
    assert aq.q1 == pytest.approx(math.cos(0.15)) and aq.q4 == pytest.approx(-math.sin(0.15))
    assert lp.time_boot_ms == 12345


def test_global_position_matches_local_and_home():
    pose = telemetry.formation_pose(_state())
    g = telemetry.global_position_int(pose, HOME, ORIGIN_M)
    assert g.relative_alt == 3000  # z up 3 m
    assert g.alt == 491000
    n, e = HOME.to_local(g.lat * 1e-7, g.lon * 1e-7)
    assert n == pytest.approx(1.0, abs=0.02) and e == pytest.approx(-2.0, abs=0.02)
    assert (g.vx, g.vy, g.vz) == (10, -20, 30)
    assert g.hdg == round(math.degrees(-0.3) % 360 * 100)
    h = telemetry.home_position(HOME, ORIGIN_M)
    assert (h.latitude, h.longitude, h.altitude) == (473977420, 85455940, 488000)


def test_sys_status_health_follows_liveness():
    live, stale = telemetry.sys_status(True), telemetry.sys_status(False)
    need = (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_GPS
        | mav.MAV_SYS_STATUS_PREARM_CHECK
    )  # fmt: skip
    for m in (live, stale):
        assert m.onboard_control_sensors_present & need == need
        assert m.onboard_control_sensors_enabled & need == need
    assert live.onboard_control_sensors_health & need == need
    assert stale.onboard_control_sensors_health == 0
    # live, but the fc's controller not heard yet: the sensors healthy, the pre-arm check not
    unticked = telemetry.sys_status(True, controller_heard=False).onboard_control_sensors_health
    assert unticked & need == need & ~mav.MAV_SYS_STATUS_PREARM_CHECK


def test_autopilot_version_announces_what_mavsdk_needs():
    v = telemetry.autopilot_version((0, 1, 0), 1)
    for cap in (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,  # as PX4: INT32 params bytewise
    ):
        assert v.capabilities & cap
    assert not v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert v.flight_sw_version >> 16 == 1


def test_stream_schedule_rates_and_intervals():
    s = telemetry.StreamSchedule({"A": 10.0, "B": 1.0, "C": 0.0})
    counts = {"A": 0, "B": 0, "C": 0}
    for k in range(1000):  # 1 s in 1 ms steps
        for name in s.due(k * 1e-3):
            counts[name] += 1
    assert counts == {"A": 10, "B": 1, "C": 0}
    s.set_interval("C", 0.5)
    assert "C" in s.due(2.0) and "C" not in s.due(2.1) and "C" in s.due(2.5)
    assert s.due(100.0).count("A") == 1  # a stall gives one message, not a burst


# ----------------------------------------------------------------------------- missions
def test_waypoints_become_timed_legs_within_the_acceleration_limit():
    items = [
        _global_item(0, 1.0, 0.0, 0.5),
        Item(1, 2, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1.0, 0.4, -1, 0, 0, 0, 0.0),
        _global_item(2, 1.0, 3.0, 0.5, p1=2.0),  # hold 2 s
        Item(3, mav.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0, 0.5, 0, 0, 0, 0, -0.5),  # NED origin, up 0.5
    ]
    plan = build_plan(items, [0.0, 0.0, 0.0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    p = plan.positions_m
    assert p[0] == pytest.approx([0, 0, 0])
    # lat/lon in 1e-7 deg: about 1 cm steps
    assert p[1] == pytest.approx([1.0, 0.0, 0.5], abs=0.01)  # north 1 = +x, up 0.5
    assert p[2] == pytest.approx([1.0, -3.0, 0.5], abs=0.01)  # east 3 = -y
    assert p[3] == pytest.approx(p[2])  # the hold
    assert p[4] == pytest.approx([0.0, 0.0, 0.5], abs=1e-6)  # local: exact
    dt = np.diff(plan.times_s)
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert dt[2] == pytest.approx(2.0)  # the hold
    legs = d > 0
    assert np.all(6 * d[legs] / dt[legs] ** 2 <= LIMITS.max_accel_m_s2 + 1e-12)

    def leg(dist, speed):
        return max(dist / speed, math.sqrt(6 * dist / LIMITS.max_accel_m_s2), LIMITS.min_leg_s)

    assert dt[0] == pytest.approx(leg(d[0], 0.2))
    assert dt[1] == pytest.approx(leg(d[1], 0.4))  # after DO_CHANGE_SPEED
    assert dt[1] < leg(d[1], 0.2)
    assert np.all(plan.velocities_m_s == 0)
    assert plan.item_time_s[0] == pytest.approx(plan.times_s[1])
    assert plan.item_time_s[2] == pytest.approx(plan.times_s[2])
    assert plan.radius_m[3] == 0.5 and plan.radius_m[0] == LIMITS.acceptance_radius_m
    resumed = build_plan(items, p[2], 0.2, HOME, LIMITS, first_seq=3, home_m=ORIGIN_M)
    assert len(resumed.positions_m) == 2  # from where it is straight to item 3, at speed 0.4
    assert resumed.times_s[1] == pytest.approx(leg(d[3], 0.4))


def test_return_to_launch_flies_back_over_home_at_its_altitude():
    rtl = Item(
        2, mav.MAV_FRAME_MISSION, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0
    )
    items = [_global_item(0, 1.0, 1.0, 0.5), _global_item(1, 2.0, 0.0, 0.8), rtl]
    plan = build_plan(items, [0.5, 0.5, 0.0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    assert plan.positions_m[-1] == pytest.approx([0.0, 0.0, 0.8], abs=0.01)
    assert plan.item_position_m[2] == pytest.approx([0.0, 0.0, 0.8], abs=0.01)


def test_missions_the_vehicle_cannot_fly_are_refused_with_the_protocol_result():
    def result_of(items):
        with pytest.raises(PlanError) as err:
            validate(items, HOME, LIMITS, home_m=ORIGIN_M)
        return err.value.result

    assert result_of([_global_item(0, 9.5, 0.0, 1.0)]) == mav.MAV_MISSION_INVALID  # fence
    assert result_of([_global_item(0, -0.6, 0.0, 1.0)]) == mav.MAV_MISSION_INVALID  # x bound
    land = _global_item(0, 0, 0, 1.0, command=mav.MAV_CMD_NAV_LAND)
    assert result_of([land, _global_item(1, 1.0, 0.0, 1.0)]) == mav.MAV_MISSION_INVALID  # not last
    assert result_of([_global_item(0, 0, 0, 1.0, command=mav.MAV_CMD_DO_SET_SERVO)]) == (
        mav.MAV_MISSION_UNSUPPORTED
    )
    timed = Item.from_message(encode_waypoints([0.0], [[0, 0, 0]], [[0, 0, 0]], 1, 1)[0])
    assert result_of([timed, _global_item(1, 0, 0, 1)]) == mav.MAV_MISSION_UNSUPPORTED
    bad_frame = Item(0, mav.MAV_FRAME_BODY_FRD, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0.0)
    assert result_of([bad_frame]) == mav.MAV_MISSION_UNSUPPORTED_FRAME
    assert result_of([]) == mav.MAV_MISSION_INVALID


def test_timed_waypoints_pass_through_unchanged():
    sent = encode_waypoints([0.0, 2.0, 5.0], [[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0.1]],
                            [[0, 0, 0], [0.1, 0, 0], [0, 0, 0]], 1, 1)  # fmt: skip
    items = [Item.from_message(m) for m in sent]
    plan = build_plan(items, [9.0, 9.0, 9.0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    assert plan.timed and plan.times_s.tolist() == [0.0, 2.0, 5.0]
    again = encode_waypoints(plan.times_s, plan.positions_m, plan.velocities_m_s, 1, 1)
    assert [m.pack(mav.MAVLink(None)) for m in again] == [m.pack(mav.MAVLink(None)) for m in sent]


def test_progress_needs_the_time_and_the_payload_close():
    items = [_global_item(0, 1.0, 0, 0), _global_item(1, 1.0, 1.0, 0)]
    plan = build_plan(items, [0, 0, 0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    prog = MissionProgress(plan, 2)
    t0 = plan.item_time_s[0]
    assert prog.update(t0 - 0.1, plan.item_position_m[0]) == []  # too early
    assert prog.update(t0 + 1.0, [0.5, 0, 0]) == []  # late but 0.5 m away
    assert prog.update(t0 + 1.0, [0.9, 0, 0]) == [0] and prog.current_seq == 1
    assert prog.update(1e3, plan.item_position_m[1]) == [1] and prog.complete
    assert prog.current_seq == 1


def test_client_upload_download_clear_and_refusal():
    replaced = []
    cm = ClientMissions(
        lambda items: validate(items, HOME, LIMITS, home_m=ORIGIN_M), replaced.append, 10
    )
    items = [_global_item(i, 0.2 * i, 0, 0.1) for i in range(4)]
    out = cm.handle(_parse(mav.MAVLink_mission_count_message(1, 1, 4, 0)), "peer", 0.0)
    for item in items:
        (peer, req), = out  # fmt: skip
        assert peer == "peer" and req.get_type() == "MISSION_REQUEST_INT"
        out = cm.handle(_parse(item.as_int_message(1, 1)), "peer", 0.1)
    assert out[0][1].get_type() == "MISSION_ACK" and out[0][1].type == mav.MAV_MISSION_ACCEPTED
    assert (out[0][1].target_system, out[0][1].target_component) == (255, 190)
    assert [(i.seq, i.x, i.y, i.command) for i in replaced[-1]] == [
        (i.seq, i.x, i.y, i.command) for i in items
    ]
    assert [i.z for i in replaced[-1]] == pytest.approx([i.z for i in items])
    # download: the client's own items back, in both encodings
    (_, count), = cm.handle(_parse(mav.MAVLink_mission_request_list_message(1, 1, 0)), "p", 1)  # fmt: skip
    assert count.count == 4
    (_, back), = cm.handle(_parse(mav.MAVLink_mission_request_int_message(1, 1, 2, 0)), "p", 1)  # fmt: skip
    assert (back.x, back.y, back.command) == (items[2].x, items[2].y, 16)
    assert back.z == pytest.approx(items[2].z)
    (_, legacy), = cm.handle(_parse(mav.MAVLink_mission_request_message(1, 1, 2, 0)), "p", 1)  # fmt: skip
    assert legacy.get_type() == "MISSION_ITEM" and legacy.x == pytest.approx(items[2].x * 1e-7)
    # fence and rally lists are empty
    (_, fence), = cm.handle(_parse(mav.MAVLink_mission_request_list_message(1, 1, 1)), "p", 1)  # fmt: skip
    assert fence.count == 0 and fence.mission_type == 1
    # a refused upload leaves the stored mission as it was, and says why
    cm.handle(_parse(mav.MAVLink_mission_count_message(1, 1, 1, 0)), "p", 2)
    out = cm.handle(_parse(_global_item(0, 30.0, 0, 1).as_int_message(1, 1)), "p", 2)
    assert out[0][1].type == mav.MAV_MISSION_INVALID
    (_, text), = out[1:]  # fmt: skip
    assert text.id == 0 and text.text.startswith("mission refused: item 0 outside the geofence")
    assert len(cm.items) == 4 and cm.items[3].x == items[3].x
    # clear
    (_, ack), = cm.handle(_parse(mav.MAVLink_mission_clear_all_message(1, 1, 0)), "p", 3)  # fmt: skip
    assert ack.type == mav.MAV_MISSION_ACCEPTED and cm.items == [] and replaced[-1] == []


def test_client_legacy_upload_and_retries():
    cm = ClientMissions(lambda items: None, lambda items: None, 10, item_timeout_s=0.5)
    (_, req), = cm.handle(_parse(mav.MAVLink_mission_count_message(1, 1, 2, 0)), "p", 0.0)  # fmt: skip
    legacy = _global_item(0, 0.1, 0.0, 0.2).as_float_message(1, 1)
    (_, req), = cm.handle(_parse(legacy), "p", 0.1)  # fmt: skip
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 1  # answers in its own dialect
    assert cm.poll(0.3) == []
    (_, again), = cm.poll(0.7)  # fmt: skip
    assert again.seq == 1
    replies = [cm.poll(1.3 + k) for k in range(5)]
    assert [r[0][1].get_type() for r in replies[:4]] == ["MISSION_REQUEST"] * 4
    (_, ack), = replies[4]  # fmt: skip
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert cm.items == []
    # MISSION_ITEM carries float32 degrees: about 4e-6 deg (0.4 m) steps at this latitude
    assert abs(Item.from_message(_parse(legacy)).x - _global_item(0, 0.1, 0.0, 0.2).x) <= 40


def test_fc_upload_against_the_flight_controllers_mission_server():
    """The bridge's uploader talks to the real fc mission server; the mission arrives intact."""
    items = [_global_item(0, 0.5, 0, 0.2), _global_item(1, 0.5, 0.5, 0.2)]
    plan = build_plan(items, [0, 0, 0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    fc_items = encode_waypoints(plan.times_s, plan.positions_m, plan.velocities_m_s, 1, 1)
    received = []
    server = MissionServer(1, 1, received.append)
    upload = FcUpload(fc_items, (1, 1))
    to_fc = upload.start(0.0)
    for _ in range(20):
        to_bridge = [r for m in to_fc for r in server.handle(_parse(m, (255, 240)), 0.0)]
        to_fc = [r for m in to_bridge for r in upload.handle(_parse(m, (1, 1)), 0.0)]
        if upload.result is not None:
            break
    assert upload.result == mav.MAV_MISSION_ACCEPTED
    (mission,) = received
    assert np.allclose(mission.times_s, plan.times_s)
    assert np.allclose(mission.positions_m, plan.positions_m, atol=1e-4)
    # a silent fc: the count is re-sent, then the upload gives up
    silent = FcUpload(fc_items, (1, 1), timeout_s=0.3, max_retries=2)
    silent.start(0.0)
    assert len(silent.poll(0.4)) == 1 and len(silent.poll(0.8)) == 1
    assert silent.poll(1.2) == [] and silent.result == mav.MAV_MISSION_OPERATION_CANCELLED


# ----------------------------------------------------------------------------- params
def test_param_protocol_read_only_writable_and_fc_backed():
    speed = {"v": 0.2}
    table = ParamTable(
        [
            Param("RO_PARAM", REAL32, "", lambda: 1.5),
            Param("RW_SPEED", REAL32, "", lambda: speed["v"],
                  lambda v: None if 0 < v <= 0.5 else "range", lambda v: speed.update(v=v)),
            Param("FC_LAW", INT32, "", lambda: 0.0, lambda v: None if v in (0, 1) else "0 or 1",
                  lambda v: (52501, (v, 0, 0, 0, 0, 0, 0))),
        ]
    )  # fmt: skip
    listed = table.list_messages()
    assert [param_id(m.param_id) for m in listed] == ["RO_PARAM", "RW_SPEED", "FC_LAW"]
    assert {m.param_count for m in listed} == {3} and [m.param_index for m in listed] == [0, 1, 2]
    assert param_id(table.read("", 1).param_id) == "RW_SPEED"
    assert table.read("FC_LAW", -1).param_type == INT32
    assert table.read("NOPE", -1) is None
    refused = table.set("RO_PARAM", 2.0, REAL32)
    assert refused.reply.param_value == 1.5 and "read-only" in refused.text
    assert table.set("RW_SPEED", 0.9, REAL32).reply.param_value == pytest.approx(0.2)
    assert table.set("RW_SPEED", NAN, REAL32).text
    ok = table.set("RW_SPEED", 0.3, REAL32)
    assert ok.reply.param_value == pytest.approx(0.3) and not ok.text
    fc = table.set("FC_LAW", int32_to_wire(1), INT32)
    assert fc.reply is None and fc.fc_command == (52501, (1.0, 0, 0, 0, 0, 0, 0))


def test_int32_parameters_travel_bytewise_both_ways_as_px4_encodes_them():
    """PARAM_VALUE out: an INT32's bytes in the float field (PX4's encoding), REAL32 as is;
    PARAM_SET in: decoded by the type it names (INT32 bytewise, REAL32 the number, as
    MAVProxy sends after an FTP load); another type is refused with the value unchanged."""
    held = {"action": 2, "speed": 0.2}
    table = ParamTable(
        [
            Param("GF_ACTION", INT32, "", lambda: float(held["action"]),
                  lambda v: None if round(v) in range(6) else "0-5",
                  lambda v: held.update(action=round(v))),
            Param("RW_SPEED", REAL32, "", lambda: held["speed"], None,
                  lambda v: held.update(speed=v)),
            Param("NEG_INT", INT32, "", lambda: -1.0),
        ]
    )  # fmt: skip
    frames = mav.MAVLink(None, 1, 1)

    def on_wire(msg) -> bytes:
        """The PARAM_VALUE payload's float field as a real MAVLink 2 frame carries it."""
        return bytes(msg.pack(frames)[10:14])

    assert on_wire(table.read("GF_ACTION", -1)) == struct.pack("<i", 2)
    assert table.read("GF_ACTION", -1).param_value == pytest.approx(2.8e-45)  # not 2.0
    assert on_wire(table.read("NEG_INT", -1)) == struct.pack("<i", -1)  # a NaN as a float
    assert on_wire(table.read("RW_SPEED", -1)) == struct.pack("<f", 0.2)
    # in: INT32 bytewise (MAVSDK, pymavlink's mavparm), REAL32 as the number (MAVProxy)
    assert table.set("GF_ACTION", int32_to_wire(3), INT32).reply is not None
    assert held["action"] == 3
    assert not table.set("GF_ACTION", 4.0, REAL32).text and held["action"] == 4
    c_cast = table.set("GF_ACTION", 1.0, INT32)  # 1.0's bytes are the int 1065353216
    assert "0-5" in c_cast.text and held["action"] == 4
    assert wire_to_int32(c_cast.reply.param_value) == 4  # the value held, bytewise
    assert "must be an integer" in table.set("GF_ACTION", 0.5, REAL32).text
    wrong = table.set("RW_SPEED", int32_to_wire(1), INT32)
    assert wrong.text == "param RW_SPEED is REAL32, sent as INT32" and held["speed"] == 0.2
    assert wrong.reply.param_value == pytest.approx(0.2)
    assert "sent as UINT8" in table.set("GF_ACTION", 4.0, mav.MAV_PARAM_TYPE_UINT8).text
    assert "sent as type 99" in table.set("GF_ACTION", 4.0, 99).text
    for value in (0, 1, 5, -1, 2**31 - 1, -(2**31)):
        assert wire_to_int32(int32_to_wire(value)) == value
    with pytest.raises(ValueError, match="signalling NaN"):
        int32_to_wire(0x7F800001)  # would arrive with its quiet bit set: 0x7FC00001
    with pytest.raises(ValueError, match="not an int32"):
        int32_to_wire(2**31)


# ----------------------------------------------------------------------------- commands
def _view(**kw):
    base = dict(armed=True, has_mission=True, resume_seq=2, payload_m=np.array([0.1, 0.2, 0.3]),
                home_m=ORIGIN_M, setpoint_fresh=True)  # fmt: skip
    base.update(kw)
    return commands.VehicleView(**base)


def _long(command, *params):
    params = list(params) + [NAN] * (7 - len(params))
    return commands.request_of(_parse(mav.MAVLink_command_long_message(1, 1, command, 0, *params)))


def test_commands_translate_with_nan_in_unused_params():
    arm = commands.translate(_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), _view(), HOME)
    assert arm == commands.ToFc(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0))
    start = commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4), _view(), HOME)
    assert start == commands.StartMission(2)  # resumes
    hold = commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 157, 4, 3), _view(armed=False), HOME)
    assert hold == commands.ToFc(mav.MAV_CMD_DO_SET_MODE, (1.0, 1.0, 0, 0, 0, 0, 0))
    assert commands.translate(_long(mav.MAV_CMD_MISSION_START, 0, 0), _view(), HOME) == (
        commands.StartMission(0)
    )
    no_mission = commands.translate(
        _long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4), _view(has_mission=False), HOME
    )
    assert no_mission.result == mav.MAV_RESULT_DENIED
    off = commands.translate(
        _long(mav.MAV_CMD_DO_SET_MODE, 1, 6), _view(setpoint_fresh=False), HOME
    )
    assert off.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 1, 6), _view(), HOME) == (
        commands.StartOffboard()
    )
    posctl = commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 1, 3), _view(), HOME)
    assert posctl.result == mav.MAV_RESULT_DENIED and "POSCTL" in posctl.text
    assert commands.translate(_long(mav.MAV_CMD_DO_PAUSE_CONTINUE, 0), _view(), HOME) == hold
    assert commands.translate(_long(mav.MAV_CMD_DO_PAUSE_CONTINUE, 1), _view(), HOME) == start
    assert commands.translate(_long(mav.MAV_CMD_NAV_LOITER_UNLIM), _view(), HOME) == hold
    current = commands.translate(_long(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 1), _view(), HOME)
    assert current == commands.SetCurrent(1)
    no_item = commands.translate(
        _long(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 1), _view(has_mission=False), HOME
    )
    assert no_item.result == mav.MAV_RESULT_DENIED
    req = commands.translate(_long(mav.MAV_CMD_REQUEST_MESSAGE, 148), _view(), HOME)
    assert req == commands.SendMessage(148)
    land = commands.ToFc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7)
    assert commands.translate(_long(mav.MAV_CMD_NAV_LAND), _view(), HOME) == land
    assert commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 6), _view(), HOME) == land
    rtl = commands.ReturnToLaunch()
    assert commands.translate(_long(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH), _view(), HOME) == rtl
    assert commands.translate(_long(mav.MAV_CMD_DO_SET_MODE, 1, 4, 5), _view(), HOME) == rtl
    takeoff = commands.translate(_long(mav.MAV_CMD_NAV_TAKEOFF), _view(), HOME)
    assert takeoff == commands.Takeoff(None)  # MIS_TAKEOFF_ALT
    up = commands.translate(_long(mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 490.5), _view(), HOME)
    assert up == commands.Takeoff(2.5)  # AMSL 490.5 = 2.5 m above home
    disarmed = commands.translate(_long(mav.MAV_CMD_NAV_TAKEOFF), _view(armed=False), HOME)
    assert disarmed.result == mav.MAV_RESULT_DENIED
    unknown = commands.translate(_long(mav.MAV_CMD_DO_SET_SERVO, 1, 1500), _view(), HOME)
    assert unknown == commands.Reply(mav.MAV_RESULT_UNSUPPORTED)


def test_reposition_global_targets():
    lat, lon = HOME.to_global(1.0, -2.0)
    msg = mav.MAVLink_command_int_message(
        1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
        -1, 1, 0, NAN, round(lat * 1e7), round(lon * 1e7), 1.5,
    )  # fmt: skip
    goto = commands.translate(commands.request_of(_parse(msg)), _view(), HOME)
    assert goto.target_m == pytest.approx([1.0, 2.0, 1.5], abs=0.02)
    here = commands.translate(_long(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, NAN, NAN, 488.5),
                              _view(), HOME)  # fmt: skip
    assert here.target_m == pytest.approx([0.1, 0.2, 0.5])  # AMSL 488.5 = 0.5 above home
    disarmed = commands.translate(_long(mav.MAV_CMD_DO_REPOSITION), _view(armed=False), HOME)
    assert disarmed.result == mav.MAV_RESULT_DENIED


# ----------------------------------------------------------------------------- config
def test_settings_load_and_bad_values_name_the_field(tmp_path):
    s = load_settings(ROOT / "config")
    assert (s.mavlink.gcs_link.port, s.mavlink.api_link.port) == (18570, 14580)
    assert s.mavlink.gcs_link.remote_address == ("127.0.0.1", 14550)
    assert s.geofence.geofence_min_m == (-10.0, -10.0, -5.0)
    assert s.state_stale_s == pytest.approx(s.mavlink.timeouts.state_stale_s)  # 1x idle pace
    paced = load_settings(ROOT / "config", speed=0.25)  # lockstep: a state every 0.8 s
    assert paced.state_stale_s == pytest.approx(s.state_stale_s + 0.6)
    assert load_settings(ROOT / "config", mode="realtime", speed=0.25).state_stale_s == (
        pytest.approx(s.state_stale_s)
    )
    with pytest.raises(ConfigError, match="--speed"):
        load_settings(ROOT / "config", speed=-1.0)
    o = load_settings(ROOT / "config", gcs_port=0, api_remote="", bind_host="0.0.0.0")
    assert o.mavlink.gcs_link.port == 0 and o.mavlink.api_link.remote_address is None
    with pytest.raises(ConfigError, match="command line"):
        load_settings(ROOT / "config", gcs_remote="nohost")
    with pytest.raises(ConfigError, match="command line: port 70000"):
        load_settings(ROOT / "config", api_port=70000)
    cfg = tmp_path / "config"
    shutil.copytree(ROOT / "config", cfg)
    text = (cfg / "mavlink.toml").read_text()
    (cfg / "mavlink.toml").write_text(text.replace("port = 18570", "port = 70000"))
    with pytest.raises(ConfigError, match=r"mavlink.toml: gcs_link.port"):
        load_settings(cfg)
    (cfg / "mavlink.toml").write_text(text.replace("speed_m_s = 0.2", "speed_m_s = 0.9"))
    with pytest.raises(ConfigError, match="mission"):
        load_settings(cfg)
    with pytest.raises(ValueError, match="allow entry"):
        parse_allow("host.example:14550")
    assert parse_allow("10.0.0.5") == ("10.0.0.5", None)
    assert parse_allow("10.0.0.5:14550") == ("10.0.0.5", 14550)
    assert load_settings(ROOT / "config", signing="on").mavlink.api_link.signing == "on"


# ----------------------------------------------------------------------------- UDP side
def test_signature_check_refuses_unsigned_forged_replayed_and_future_frames(tmp_path):
    key = udp_signing.passphrase_key("correct horse")
    msg = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, *[0.0] * 7)

    def frame(secret, stamp):
        sender = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        if secret is not None:
            sender.signing.secret_key, sender.signing.sign_outgoing = secret, True
            sender.signing.timestamp = stamp
        return msg.pack(sender)

    now = udp_signing.timestamp_now()
    check = udp_signing.Verifier(key)
    assert check.check(frame(None, 0)) == "unsigned"
    assert check.check(frame(udp_signing.passphrase_key("wrong"), now)) == "bad_signature"
    good = frame(key, now)
    assert check.check(good) is None
    assert check.check(good) == "replayed"  # the same frame again
    hour = 3600 * udp_signing.TICKS_PER_S
    assert check.check(frame(key, now + hour)) == "future"  # cannot poison the stream
    assert check.check(frame(key, now + 5)) is None  # the stream goes on
    assert udp_signing.Verifier(key).check(frame(key, now - hour)) == "replayed"  # an old stream
    # pymavlink accepts the bridge's signed frames with the same key
    link_mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    udp_signing.Signer(link_mav, key, 0).before_pack()
    client = mav.MAVLink(None)
    client.signing.secret_key = key
    assert client.decode(bytearray(msg.pack(link_mav))).get_type() == "COMMAND_LONG"
    # key files: derived from the bus key, a stored one wins, a readable one is refused
    ring = tmp_path / "keys"
    ring.mkdir()
    (ring / "255-240.key").write_bytes(b"bus key bytes")
    derived, source = udp_signing.load_key(ring, "gcs")
    assert derived == udp_signing.passphrase_key(udp_signing.derived_passphrase(ring, "gcs"))
    assert derived != udp_signing.load_key(ring, "api")[0] and "derived" in source
    path = udp_signing.store_key(ring, "gcs", key)
    assert udp_signing.load_key(ring, "gcs")[0] == key and path.stat().st_mode & 0o777 == 0o600
    path.chmod(0o644)
    with pytest.raises(ValueError, match="readable by others"):
        udp_signing.load_key(ring, "gcs")
    allow = Admission(allow=(("10.0.0.5", None), ("127.0.0.1", 14550)))
    assert allow.allows(("10.0.0.5", 1234)) and allow.allows(("127.0.0.1", 14550))
    assert not allow.allows(("127.0.0.1", 14551)) and Admission().allows(("1.2.3.4", 1))


def test_ftp_ping_timesync_answers_and_the_datalink_monitor():
    def request(opcode, seq=9):
        return bytes([seq, 0, 3, opcode, 0, 0, 0, 0, 0, 0, 0, 0]).ljust(251, b"\0")

    server = ftp.FtpServer(lambda path: b"x" * 300 if path == ftp.PARAM_FILE else None)
    for opcode, reply, error in (
        (4, ftp.NAK, 10),  # OpenFileRO of no path: FileNotFound
        (5, ftp.NAK, 4),  # ReadFile on a session not open
        (6, ftp.NAK, 9),
        (99, ftp.NAK, 7),
    ):
        (out,) = server.answer(request(opcode))
        assert len(out) == 251 and out[0] == 10  # seq + 1
        assert (out[2], out[3], out[4], out[5], out[12]) == (3, reply, 1, opcode, error)
    assert server.answer(request(2))[0][3] == ftp.ACK  # ResetSessions
    assert server.answer(request(ftp.NAK)) == [] and server.answer(b"\x01") == []
    ping = _parse(mav.MAVLink_ping_message(42, 3, 0, 0))
    reply = pings.ping_reply(ping)
    assert (reply.time_usec, reply.seq, reply.target_system, reply.target_component) == (
        42, 3, 255, 190,
    )  # fmt: skip
    assert pings.ping_reply(_parse(mav.MAVLink_ping_message(42, 3, 255, 190))) is None
    sync = pings.timesync_reply(_parse(mav.MAVLink_timesync_message(0, 77)), 5_000)
    assert (sync.tc1, sync.ts1) == (5_000, 77)
    assert pings.timesync_reply(_parse(mav.MAVLink_timesync_message(1, 77)), 5_000) is None
    link = datalink.DatalinkMonitor()
    assert not link.check(100.0, 10.0)  # no ground station heard yet: nothing to lose
    assert not link.heard(0.0) and not link.check(10.0, 10.0)
    assert link.check(10.5, 10.0) and not link.check(11.0, 10.0)  # reported once
    assert link.heard(12.0) and not link.heard(12.5)


def test_default_telemetry_values_and_the_new_commands():
    state = _state()
    pose = telemetry.formation_pose(state)
    raw = telemetry.gps_raw_int(pose, HOME)
    pos = telemetry.global_position_int(pose, HOME, ORIGIN_M)
    assert (raw.lat, raw.lon, raw.alt, raw.fix_type) == (pos.lat, pos.lon, pos.alt, 3)
    assert raw.vel == round(math.hypot(0.1, 0.2) * 100) and raw.satellites_visible == 255
    bat = telemetry.battery_status()  # "not measured" as MAVLink defines it
    assert bat.voltages == [65535] * 10 and (bat.current_battery, bat.battery_remaining) == (-1, -1)
    alt = telemetry.altitude(pose, HOME, ORIGIN_M)
    assert (alt.altitude_relative, alt.altitude_amsl) == pytest.approx((3.0, 491.0))
    assert math.isnan(alt.altitude_terrain)
    hud = telemetry.vfr_hud(pose, HOME, [500.0] * 8, 1000.0)
    assert (hud.throttle, hud.climb, hud.alt) == (25, pytest.approx(-0.3), pytest.approx(491.0))
    assert telemetry.system_time(1234, 1.5).time_unix_usec == 1_500_000
    speed = commands.translate(_long(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 0.3, -1), _view(), HOME)
    assert speed.speed_m_s == pytest.approx(0.3)
    keep = commands.translate(_long(mav.MAV_CMD_DO_CHANGE_SPEED, 1, -1), _view(), HOME)
    assert keep == commands.ChangeSpeed(None)
    assert commands.translate(_long(mav.MAV_CMD_DO_CHANGE_SPEED, 3, 1), _view(), HOME).result == (
        mav.MAV_RESULT_DENIED
    )
    interval = commands.translate(_long(mav.MAV_CMD_GET_MESSAGE_INTERVAL, 24), _view(), HOME)
    assert interval == commands.GetInterval(24)
    home = commands.translate(_long(mav.MAV_CMD_DO_SET_HOME, 1), _view(), HOME)
    assert home.result == mav.MAV_RESULT_DENIED and "start pose" in home.text


def test_land_and_loiter_time_items_and_the_auto_sequences():
    loiter = _global_item(1, 1.0, 1.0, 0.5, command=mav.MAV_CMD_NAV_LOITER_TIME, p1=3.0)
    land = Item(2, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_LAND, 0, 1,
                0, 0, 0, NAN, 0, 0, 0.0)  # fmt: skip
    items = [_global_item(0, 1.0, 0.0, 0.5), loiter, land]
    plan = build_plan(items, [0, 0, 0], 0.2, HOME, LIMITS, home_m=ORIGIN_M)
    assert plan.land_at_end
    assert plan.item_position_m[2] == pytest.approx([1.0, -1.0, 0.0], abs=0.01)  # down, there
    assert plan.item_time_s[2] - plan.item_time_s[1] > 3.0  # the loiter time, then the descent
    rise = auto_modes.takeoff([0.5, 0.2, 0.1], 2.5, ORIGIN_M)
    assert rise.mode == px4.TAKEOFF and not rise.land_at_end
    assert rise.targets[0] == pytest.approx([0.5, 0.2, 2.5])
    home = auto_modes.return_to_launch([0.5, 0.2, 0.1], 1.0, ORIGIN_M)
    assert [t.tolist() for t in home.targets] == [[0.5, 0.2, 1.0], [0.0, 0.0, 1.0]]
    assert home.land_at_end and not home.reached([0.5, 0.2, 0.1], 0.4)
    high = auto_modes.return_to_launch([0.5, 0.2, 2.0], 1.0, ORIGIN_M)  # above: no climb
    assert [t.tolist() for t in high.targets] == [[0.0, 0.0, 2.0]]
    assert px4.reported_mode(Mode.GOTO, True, False, False, auto=px4.RTL) == px4.RTL
    assert px4.reported_mode(Mode.MISSION, True, False, False, auto=px4.RTL) == px4.MISSION


def test_a_simulator_state_is_streamed_once_per_stream_and_link():
    """Lockstep idles at 5 Hz under 10 Hz streams: no position is sent twice (issue 25)."""
    from bridge.node import MavlinkBridge

    class NoBus:
        def subscribe(self, names, callback):
            pass

    bridge = MavlinkBridge(load_settings(ROOT / "config"), NoBus())
    bridge.seen.sim_state(_state(), 0.0)  # one state heard
    assert not bridge._repeats_state("gcs", "LOCAL_POSITION_NED")
    assert bridge._repeats_state("gcs", "LOCAL_POSITION_NED")
    assert not bridge._repeats_state("api", "LOCAL_POSITION_NED")  # each link its own
    assert not bridge._repeats_state("gcs", "HEARTBEAT") and not bridge._repeats_state(
        "gcs", "HEARTBEAT"
    )


def test_odometry_and_estimator_status():
    pose = telemetry.formation_pose(_state())
    odo = telemetry.odometry(pose)
    assert (odo.frame_id, odo.child_frame_id) == (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD)
    assert [odo.x, odo.y, odo.z] == pytest.approx(list(pose.position_ned))
    speed = math.sqrt(odo.vx**2 + odo.vy**2 + odo.vz**2)  # rotated, not scaled
    assert speed == pytest.approx(float(np.linalg.norm(pose.velocity_ned)), rel=1e-5)
    assert math.isnan(odo.pose_covariance[0])
    assert telemetry.estimator_status(0, True).flags & mav.ESTIMATOR_POS_HORIZ_ABS
    assert telemetry.estimator_status(0, False).flags == 0


def test_a_link_drops_senders_outside_its_allowlist_and_counts_garbage():
    """Real UDP sockets, no bus: the allowlist (issue 24 item 2's second option)."""
    import socket
    import time

    from bridge.links import UdpLink

    got = []
    beat = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    frame = beat.pack(mav.MAVLink(None, srcSystem=255, srcComponent=190))
    for allow, delivered in ((("127.0.0.1", 9),), False), ((("127.0.0.1", None),), True):
        link = UdpLink("t", "127.0.0.1", 0, None, lambda m, lk, a: got.append(m),
                       Admission(allow=allow))  # fmt: skip
        link.start()
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
                sender.sendto(frame, ("127.0.0.1", link.port))
                sender.sendto(b"\x00garbage", ("127.0.0.1", link.port))
                me = ("127.0.0.1", sender.getsockname()[1])
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline and (
                    link.dropped + link.received + min(link.bad_bytes, 1) < 2
                ):
                    time.sleep(0.02)
            if delivered:
                assert link.received == 1 and link.bad_bytes >= 1 and not link.dropped
                assert link.targets() == [me]  # a peer once admitted
            else:
                assert link.drops["not_allowed"] == 2 and link.received == 0
                assert link.targets() == []  # no telemetry to a sender it dropped
        finally:
            link.close()
    assert len(got) == 1


def test_an_uploaded_geofence_is_parsed_stored_and_allows_points():
    from bridge import fence

    def vertex(seq, north, east, command=mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n=4):
        return _global_item(seq, north, east, 0.0, command=command, p1=n)

    square = [vertex(0, -2, -2), vertex(1, -2, 2), vertex(2, 2, 2), vertex(3, 2, -2)]
    hole = _global_item(4, 1.0, 0.0, 0.0, command=mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, p1=0.5)
    from common.geofence import UploadedFence

    f = UploadedFence(fence.parse([*square, hole], HOME))
    assert f.allows([0.0, 0.0, 5.0]) and not f.allows([3.0, 0.0, 0.0])  # outside the square
    assert not f.allows([1.0, 0.0, 0.0]) and f.allows([1.0, 0.8, 0.0])  # in / out of the hole
    assert UploadedFence().allows([100.0, 0.0, 0.0])  # no fence: the box alone decides
    with pytest.raises(PlanError):
        fence.parse(square[:3], HOME)  # 3 of 4 vertices
    # the fence travels as its own mission_type list, downloaded back as uploaded
    got = []
    cm = ClientMissions(lambda items: None, lambda items: None, 16,
                        validate_fence=lambda items: fence.parse(items, HOME),
                        on_fence=got.append)  # fmt: skip
    peer, t = "peer", 0.0
    FENCE = mav.MAV_MISSION_TYPE_FENCE
    out = cm.handle(_parse(mav.MAVLink_mission_count_message(1, 1, 5, FENCE)), peer, t)
    for item in [*square, hole]:
        assert out[0][1].mission_type == FENCE
        out = cm.handle(_parse(item.as_int_message(1, 1, FENCE)), peer, t)
    assert out[0][1].get_type() == "MISSION_ACK" and out[0][1].type == mav.MAV_MISSION_ACCEPTED
    assert len(got[-1]) == 5 and cm.items == []
    count = cm.handle(_parse(mav.MAVLink_mission_request_list_message(1, 1, FENCE)), peer, t)
    assert count[0][1].count == 5
    cm.handle(
        _parse(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_ALL)), peer, t
    )
    assert got[-1] == [] and cm.fence == []
    rally = cm.handle(_parse(mav.MAVLink_mission_count_message(1, 1, 1, 2)), peer, t)
    assert rally[0][1].type == mav.MAV_MISSION_UNSUPPORTED and rally[0][1].mission_type == 2
    assert rally[1][1].text == "rally points unsupported: RTL returns over home"  # says why


def test_one_geofence_box_and_margin_for_the_bridge_and_the_fc(tmp_path):
    """The bridge sends the payload only where the fc accepts it: the simulator's box less
    reach.toml's margin (common/geofence.py), checked target by target in bridge/fence.py."""
    from bridge.fence import target_error
    from common.geofence import UploadedFence as Fence
    from common.geofence import Zone
    from common.reach import load_reach

    s = load_settings(ROOT / "config")
    assert s.fence == load_reach(ROOT / "config")[1]
    assert s.fence.min_m == pytest.approx((-8.8, -8.8, -3.8))
    box, x_min = s.fence, s.bounds.payload_x_min_m
    free = Fence()
    assert target_error(free, [0.0, 0.0, 1.0], box, x_min) == ""
    for bad in ([0.0, 0.0, 19.0], [0.0, NAN, 1.0], [math.inf, 0.0, 1.0]):
        assert target_error(free, bad, box, x_min).startswith("outside the geofence: target")
    assert target_error(free, [x_min - 0.1, 0.0, 1.0], box, x_min).startswith("below the payload")
    disc = Fence((Zone(True, center=np.array([0.0, 0.0]), radius_m=1.0),))
    assert target_error(disc, [2.0, 0.0, 1.0], box, x_min).startswith("outside the uploaded")
    assert disc.path_error([0.0, 0.0, 1.0], [[0.5, 0.0, 1.0]]) == ""
    assert free.path_error([0.0, 0.0, 1.0], [[5.0, 0.0, 1.0]]) == ""  # no zones: the box only
    cfg = tmp_path / "config"
    shutil.copytree(ROOT / "config", cfg)
    mavlink = (cfg / "mavlink.toml").read_text()
    (cfg / "mavlink.toml").write_text(
        mavlink.replace("[mission]", "[mission]\ngeofence_margin_m = 1.2", 1)
    )
    with pytest.raises(ConfigError, match="mission.geofence_margin_m: this setting moved to reach"):
        load_settings(cfg)
    (cfg / "mavlink.toml").write_text(mavlink)
    reach = (cfg / "reach.toml").read_text()
    (cfg / "reach.toml").write_text(
        reach.replace("geofence_margin_m = 1.2", "geofence_margin_m = 10.0")
    )
    with pytest.raises(ConfigError, match="reach.toml geofence_margin_m = 10.0 m leaves no room"):
        load_settings(cfg)
    (cfg / "reach.toml").write_text(reach)
    sim = (cfg / "sim.toml").read_text()
    (cfg / "sim.toml").write_text(sim.replace("[10.0, 10.0, 20.0]", "[10.0, -20.0, 20.0]", 1))
    with pytest.raises(ConfigError, match=r"sim.toml: divergence: geofence_min_m\[1\]"):
        load_settings(cfg)


def test_the_fence_is_checked_along_each_leg():
    """A leg between two allowed points that crosses an exclusion circle or leaves a concave
    inclusion polygon is refused where it first leaves; a leg beside the hole passes; with
    two inclusion zones a point must be inside one of them (PX4's geofence.cpp). World x, y, m."""
    from common.geofence import UploadedFence, Zone

    def Fence(zones):
        return UploadedFence(tuple(zones))

    square = Zone(True, vertices=np.array([[-2, -2], [2, -2], [2, 2], [-2, 2]], float))
    hole = Zone(False, center=np.array([1.0, 0.0]), radius_m=0.5)
    f = Fence([square, hole])
    point = f.first_outside_on_leg([0, 0, 1], [1.8, 0, 1])  # both ends allowed, the hole between
    assert point is not None and np.linalg.norm(point[:2] - [1.0, 0.0]) <= 0.5
    assert f.first_outside_on_leg([0, -1, 1], [1.8, -1, 1]) is None  # beside the hole
    ell = Zone(True, vertices=np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]], float))
    cut = Fence([ell]).first_outside_on_leg([3, 0.5, 0], [0.5, 3, 0])  # across the notch
    assert cut is not None and cut[0] > 1 and cut[1] > 1
    other = Zone(True, vertices=np.array([[1, 0], [1, 4], [4, 4], [4, 0]], float))
    # across the notch of ell into other: inside one zone or the other all the way
    assert Fence([ell, other]).first_outside_on_leg([3, 0.5, 0], [3.5, 3, 0]) is None
    out = Fence([ell, other]).first_outside_on_leg([3, 0.5, 0], [5, 0.5, 0])  # out of both
    assert out is not None and out[0] > 4
    # from outside (flying back in): checked from where it enters; out again is refused
    assert f.first_outside_on_leg([3, 0, 1], [1.8, 0, 1]) is None
    back_out = f.first_outside_on_leg([3, 0, 1], [0, 0, 1])  # in, then through the hole
    assert back_out is not None and np.linalg.norm(back_out[:2] - [1.0, 0.0]) <= 0.5
    assert f.first_outside_on_leg([3, 0, 1], [3, 1, 1]) is not None  # never in: the end


def test_the_estimate_is_seen_as_the_truth_it_estimates():
    """TANDEM_ESTIMATE's 26-state (flight/estimator.py's of the same truth) gives the pose the
    truth gives: Euler angles and rates back to quaternions and body rates."""
    from flight.estimator import state_of

    s = _state()
    truth, est = telemetry.formation_pose(s), telemetry.estimate_pose(s.time_usec, state_of(s))
    assert est.time_boot_ms == truth.time_boot_ms
    for field in ("position_ned", "velocity_ned", "q_ned", "rates_frd"):
        assert getattr(est, field) == pytest.approx(getattr(truth, field), abs=1e-9), field
    std = np.full(26, 0.01)
    std[0] = 0.002  # payload x: north
    odo = telemetry.odometry(est, std)
    assert odo.pose_covariance[0] == pytest.approx(4e-6)  # var north
    assert odo.pose_covariance[15] == pytest.approx(0.5e-4)  # var roll: mean of two quads
    assert odo.pose_covariance[1] == 0.0 and odo.velocity_covariance[6] == pytest.approx(1e-4)


def test_the_bridge_on_sensors_streams_the_fc_estimate(tmp_path):
    """timing.toml sensors = "simulated": positions and ESTIMATOR_STATUS are the fc's, the
    truth only when it flies on the truth."""
    from bridge.node import MavlinkBridge
    from flight.estimator import state_of
    from messages.state import encode_sim_state
    from tests.sil import make_config_dir

    class NoBus:
        def subscribe(self, names, callback):
            pass

    s = _state()
    x = state_of(s)
    x[0] += 0.5  # the estimate is off by 0.5 m in x (north)
    est = mav.MAVLink_tandem_estimate_message(s.time_usec + 10_000, x.tolist(), [0.01] * 26,
                                              [0.0] * 6, 0, 0.5)  # fmt: skip
    status = mav.MAVLink_estimator_status_message(0, 5, 0, 0.5, 0.5, 0, 0, 0, 0.001, 0.002)
    for sensors, north in (("simulated", 1.5), ("truth", 1.0)):
        settings = load_settings(make_config_dir(tmp_path / sensors, sensors=sensors))
        bridge = MavlinkBridge(settings, NoBus())
        bridge.seen.fc_rx_s = 1e18  # the fc is heard
        bridge.seen.fc_heartbeat = mav.MAVLink_heartbeat_message(
            2, 12, 0, 0, mav.MAV_STATE_ACTIVE, 3
        )
        for msg in (encode_sim_state(s), est, status):
            bridge._handle_bus(
                _parse(msg, (1, 25) if msg is not est and msg is not status else (1, 1))
            )
        position = bridge._build(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        assert position.x == pytest.approx(north, abs=1e-6), sensors
        estimator = bridge._build(mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
        assert (estimator.pos_horiz_accuracy == pytest.approx(0.001)) == (sensors == "simulated")


def test_the_pace_cap_slows_a_flat_out_lockstep_until_its_lease_lapses():
    """MAV_CMD_TANDEM_SET_PACE as the simulator takes it: the slower of timing.toml's pace and
    the cap, re-anchored on a change and after a reset; a lapsed lease lifts it; bad values
    are refused."""
    from sim.commands import PaceRequest, decode_sim_command
    from sim.pacing import LockstepPacer, PaceCap

    cap = PaceCap()
    cap.set(1.0, 5.0, now_s=100.0)
    assert cap.pace(104.9) == 1.0 and cap.pace(105.0) == 0.0
    flat, slow = LockstepPacer(0.0), LockstepPacer(0.5)
    for pacer in (flat, slow):
        pacer.set_cap(1.0)
        pacer.step_started(10.0, 2.0)
    assert flat.delay_s(10.0, 3.0) == pytest.approx(1.0)  # 1 s of sim time: 1 s of wall
    assert slow.delay_s(10.0, 3.0) == pytest.approx(2.0)  # timing.toml's slower pace stays
    slow.step_started(20.0, 0.0)  # a reset parked the simulator at t = 0: paced from there
    assert slow.delay_s(20.0, 1.0) == pytest.approx(2.0)
    flat.set_cap(0.0)
    assert flat.delay_s(10.0, 3.0) == 0.0
    ask = _parse(mav.MAVLink_command_long_message(1, 25, mav.MAV_CMD_TANDEM_SET_PACE, 0,
                                                  1.0, 5.0, 0, 0, 0, 0, 0), (255, 240))  # fmt: skip
    assert decode_sim_command(ask, 1, 25) == PaceRequest(1.0, 5.0, (255, 240))
    assert PaceRequest(1.0, 5.0, (255, 240)).error() is None
    for pace, lease in ((0.5, 5.0), (NAN, 5.0), (1.0, 0.0), (1.0, 61.0)):
        assert PaceRequest(pace, lease, (255, 240)).error(), (pace, lease)


def test_a_long_text_goes_out_in_one_frame_cut_at_a_word():
    """pymavlink 2.4 shows each chunk of a chunked STATUSTEXT as a message: one frame each."""
    from bridge.texts import one_frame, statustext

    assert one_frame("short") == b"short"
    long = "mission refused: item 12 outside the geofence: [30.0, 0.0, 1.0] m"
    cut = one_frame(long)
    assert cut == b"mission refused: item 12 outside the geofence..." and len(cut) <= 50
    assert len(one_frame("x" * 80)) == 50  # no space: cut mid-word
    assert len(one_frame("é" * 40)) <= 50  # whole UTF-8 characters only
    one_frame("é" * 40).decode("utf-8")
    msg = _parse(statustext(mav.MAV_SEVERITY_WARNING, long), (1, 1))
    assert (msg.id, msg.chunk_seq) == (0, 0) and msg.text == cut.decode()


def test_param_pck_over_ftp_is_the_parameter_table_as_mavproxy_reads_it():
    """OpenFileRO @PARAM/param.pck (MAVProxy's query too), a burst read in 100-byte packets,
    the last marked complete; MAVProxy's own decoder reads every parameter back."""
    from MAVProxy.modules.lib.param_ftp import ftp_param_decode

    from bridge.node import MavlinkBridge

    class NoBus:
        def subscribe(self, names, callback):
            pass

    bridge = MavlinkBridge(load_settings(ROOT / "config"), NoBus())
    server = bridge.ftp

    def op(opcode, session=7, size=0, offset=0, data=b""):
        head = struct.pack("<HBBBBBBI", 1, session, opcode, size or len(data), 0, 0, 0, offset)
        return server.answer((head + data).ljust(251, b"\0"), "client")

    (opened,) = op(4, data=b"@PARAM/param.pck?withdefaults=1")
    assert (opened[2], opened[3], opened[4]) == (7, ftp.ACK, 4)  # the client's session, size
    size = struct.unpack("<I", bytes(opened[12:16]))[0]
    burst = op(15, size=100)
    assert [p[3] for p in burst] == [ftp.ACK] * len(burst) and len(burst) == -(-size // 100)
    assert [p[6] for p in burst] == [0] * (len(burst) - 1) + [1]  # burst_complete on the last
    data = b"".join(bytes(p[12 : 12 + p[4]]) for p in burst)
    assert len(data) == size and op(5, size=50, offset=size)[0][12] == 6  # EndOfFile
    decoded = ftp_param_decode(data)
    values = {n.decode(): v for n, v, _ in decoded.params}
    assert list(values) == [p.name for p in bridge.params.params]
    assert values["NAV_DLL_ACT"] == 0 and values["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert op(1)[0][3] == ftp.ACK and op(5, size=50)[0][12] == 4  # closed: InvalidSession


def test_the_simulator_is_paced_while_a_client_is_connected_and_told_once():
    """bridge/client_pace.py: asked on the first turn with a client, renewed every second,
    the answer told once (none in time: refused), lifted when the last client is forgotten."""
    from bridge.client_pace import PACE_RENEW_S, ClientPace, PaceAnswer, PaceTurn
    from bridge.links import PEER_FORGET_S

    cap = ClientPace(pace=1.0, ack_timeout_s=0.5)
    assert cap.poll(0.0) == PaceTurn()  # nobody connected: nothing asked
    cap.heard(("gcs", ("127.0.0.1", 14550)), 1.0)
    assert cap.poll(1.0) == PaceTurn(send=1.0)
    assert cap.poll(1.2) == PaceTurn()  # not due for renewal, answer not late yet
    assert cap.answered(mav.MAV_RESULT_ACCEPTED) == PaceAnswer.PACED
    assert cap.answered(mav.MAV_RESULT_ACCEPTED) is None  # a renewal's answer: told already
    assert cap.poll(1.0 + PACE_RENEW_S) == PaceTurn(send=1.0)
    assert cap.poll(2.0 + PEER_FORGET_S) == PaceTurn(send=0.0, lifted=True)
    assert cap.answered(mav.MAV_RESULT_ACCEPTED) is None  # the lift's answer
    late = ClientPace(pace=2.0, ack_timeout_s=0.5)
    late.heard("client", 0.0)
    assert late.poll(0.0).send == 2.0
    assert late.poll(0.6) == PaceTurn(answer=PaceAnswer.REFUSED)  # no answer in time
    assert late.answered(mav.MAV_RESULT_ACCEPTED) is None


def test_the_bridge_drops_its_fence_copy_when_a_restarted_fc_has_none(tmp_path):
    """The fc keeps an uploaded fence only as long as its process: the bridge, hearing the fc
    again after fc_lost_s, asks it for its fence (MISSION_REQUEST_LIST, FENCE); a count of 0
    drops the bridge's copy (downloads, its own checks) and tells the clients."""
    from bridge.node import MavlinkBridge
    from common.geofence import Zone
    from tests.sil import make_config_dir

    class Bus:
        sent: list = []

        def subscribe(self, names, callback):
            pass

        def publish(self, msg):
            self.sent.append(msg)

    bus = Bus()
    bridge = MavlinkBridge(load_settings(make_config_dir(tmp_path)), bus)
    texts = []
    bridge.text = lambda severity, text, *a, **k: texts.append(text)
    zone = Zone(True, center=np.array([0.0, 0.0]), radius_m=2.0)
    items = [_global_item(0, 0.0, 0.0, 0.0, command=mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, p1=2)]
    bridge.vehicle.missions.store_fence(items)
    assert bridge.tune.fence.zones and bridge.tune.fence.zones[0].radius_m == zone.radius_m
    heartbeat = mav.MAVLink_heartbeat_message(2, 12, 0, 0, mav.MAV_STATE_ACTIVE, 3)
    bridge._handle_bus(_parse(heartbeat, (1, 1)))  # first heard (or again): asked
    asked = [m for m in bus.sent if m.get_type() == "MISSION_REQUEST_LIST"]
    assert len(asked) == 1 and asked[0].mission_type == mav.MAV_MISSION_TYPE_FENCE
    bridge._handle_bus(_parse(heartbeat, (1, 1)))  # heard on time: not asked again
    assert len([m for m in bus.sent if m.get_type() == "MISSION_REQUEST_LIST"]) == 1
    count = mav.MAVLink_mission_count_message(255, 240, 1, mav.MAV_MISSION_TYPE_FENCE)
    bridge._handle_bus(_parse(count, (1, 1)))  # the fc still has it: kept
    assert bridge.vehicle.missions.fence == items
    count = mav.MAVLink_mission_count_message(255, 240, 0, mav.MAV_MISSION_TYPE_FENCE)
    bridge._handle_bus(_parse(count, (1, 1)))
    assert bridge.vehicle.missions.fence == [] and not bridge.tune.fence.zones
    assert texts[-1] == "geofence gone: the fc restarted; upload it again"
