"""The bridge's pure cores that bridge/node.py calls, each without a bus or a socket:
the parameter table over ``Tunables``, the bus view and its telemetry, the drop reports,
the fc's pending ACKs, the offboard stream, the text repeat limit, SETUP_SIGNING."""

from __future__ import annotations

import numpy as np
import pytest

from bridge import px4, streams, udp_signing
from bridge.bus_view import BusView
from bridge.config import load_settings
from bridge.drop_reports import DROPS_BATCH_S, DROPS_TEXT_S, DropReports
from bridge.fc_acks import PendingAcks
from bridge.geo import HomeProjection
from bridge.offboard import OffboardSetpoints, SetpointIn
from bridge.params import INT32, REAL32, wire_to_int32
from bridge.texts import TEXT_MIN_INTERVAL_S, RepeatLimit
from bridge.vehicle_params import Tunables, vehicle_params
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays
from tests.sil import ROOT


@pytest.fixture(scope="module")
def settings():
    return load_settings(ROOT / "config")


def test_params_set_the_tunables_here_or_ask_the_fc(settings):
    tune = Tunables.of(settings)
    table = vehicle_params(settings, tune, sysid=1)
    assert table.set("TDM_WP_SPEED", 0.3, REAL32).text == ""
    assert tune.speed_m_s == pytest.approx(0.3)
    assert "must be in (0," in table.set("TDM_WP_SPEED", 99.0, REAL32).text
    assert tune.speed_m_s == pytest.approx(0.3)  # a refused value leaves it
    table.set("NAV_ACC_RAD", 0.25, REAL32)
    assert tune.limits.acceptance_radius_m == pytest.approx(0.25)
    table.set("NAV_DLL_ACT", 2.0, REAL32)  # REAL32 of an INT32 is taken as the number
    assert tune.dll_action == 2 and isinstance(tune.dll_action, int)
    # the fc's own: a command, and the value only once the fc accepted it
    outcome = table.set("GF_MAX_HOR_DIST", 7.5, REAL32)
    assert outcome.reply is None
    command, params = outcome.fc_command
    assert command == mav.MAV_CMD_TANDEM_SET_GEOFENCE
    assert params[:3] == (float(tune.gf_action), 7.5, tune.fence.max_ver_dist_m)
    assert tune.fence.max_hor_dist_m != 7.5
    tune.fc_accepted(command, params)
    assert tune.fence.max_hor_dist_m == 7.5
    law = table.read("TDM_CTRL_LAW", -1)
    assert wire_to_int32(law.param_value) == -1 and law.param_type == INT32  # not heard yet
    tune.fc_accepted(mav.MAV_CMD_TANDEM_SET_CONTROLLER, (1.0, 0, 0, 0, 0, 0, 0))
    assert wire_to_int32(table.read("TDM_CTRL_LAW", -1).param_value) == 1


def _state(sim_status=mav.TANDEM_SIM_STATUS_RUNNING) -> SimStateArrays:
    level = np.array([[1.0, 0.0, 0.0, 0.0]] * 2)
    return SimStateArrays(
        time_usec=2_000_000, tick=10, quad_pos=np.zeros((2, 3)), quad_vel=np.zeros((2, 3)),
        quad_q=level, quad_rates=np.zeros((2, 3)), payload_pos=np.array([0.5, -0.25, 1.0]),
        payload_vel=np.zeros(3), cable_tension=np.ones(2), cable_taut=np.array([True, True]),
        rotor_speed=np.full(8, 400.0), sim_status=sim_status,
    )  # fmt: skip


def _status(now_s: float) -> streams.Status:
    return streams.Status(
        now_s=now_s, wall_s=1.7e9, mode=px4.LOITER, armed=True, controller_heard=True, errors_comm=3,
        home=HomeProjection(47.0, 8.0, 400.0), rotor_speed_max=800.0,
        sw_version=(1, 2, 3), sysid=1,
    )  # fmt: skip


def test_the_bus_view_builds_telemetry_only_while_fresh_and_live():
    view = BusView(on_estimate=False, stale_s=1.0, fc_lost_s=3.0)
    pos_id, hb_id = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_HEARTBEAT
    assert streams.build(view, pos_id, _status(0.0)) is None  # no state yet
    assert streams.build(view, hb_id, _status(0.0)) is None  # no fc yet
    assert view.fc_heard(mav.MAVLink_heartbeat_message(2, 12, 0, 0, mav.MAV_STATE_ACTIVE, 3), 10.0)
    assert not view.fc_heard(view.fc_heartbeat, 11.0)  # heard on time
    view.sim_state(_state(), 11.0)
    assert view.poses_rx == 1 and view.live(11.5)
    lp = streams.build(view, pos_id, _status(11.5))
    assert (lp.x, lp.y, lp.z) == pytest.approx((0.5, 0.25, -1.0))  # NED
    assert streams.build(view, hb_id, _status(11.5)).system_status == mav.MAV_STATE_ACTIVE
    assert streams.build(view, mav.MAVLINK_MSG_ID_SYS_STATUS, _status(11.5)).errors_comm == 3
    assert streams.build(view, pos_id, _status(12.5)) is None  # stale
    assert not view.live(12.5)
    assert streams.build(view, hb_id, _status(14.5)) is None  # the fc lost
    assert view.vehicle_ns(11.25, 0) == round(2.25e9)  # sim time + monotonic since the state
    view.sim_state(_state(mav.TANDEM_SIM_STATUS_DIVERGED), 15.0)
    view.fc_heard(view.fc_heartbeat, 15.0)
    assert streams.build(view, hb_id, _status(15.0)).system_status == mav.MAV_STATE_EMERGENCY
    assert not view.live(15.0)
    assert streams.build(view, 999_999, _status(15.0)) is None  # unknown id


def test_an_estimate_view_keeps_the_truth_for_missions_and_shows_the_estimate():
    view = BusView(on_estimate=True, stale_s=1.0, fc_lost_s=3.0)
    view.sim_state(_state(), 1.0)
    assert view.pose is None and view.poses_rx == 0  # the truth is not what clients see
    x = np.zeros(26)
    x[0:6:2] = [2.0, 0.0, 1.5]  # payload x, y, z (each followed by its rate)
    view.estimate(2_000_000, x, np.full(26, 0.01), 1.0)
    assert view.poses_rx == 1 and view.pose.position_ned == pytest.approx([2.0, 0.0, -1.5])
    assert view.payload_m() == pytest.approx([0.5, -0.25, 1.0])


def test_link_streams_set_and_get_intervals_per_link_and_send_a_state_once():
    rates = {"HEARTBEAT": 1.0, "LOCAL_POSITION_NED": 10.0, "SYS_STATUS": 0.0}
    links = streams.LinkStreams(rates)
    lp = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert links.interval_us("gcs", lp) == 100_000
    assert links.set_interval("gcs", lp, 5_000) == (mav.MAV_RESULT_ACCEPTED, "")
    assert links.interval_us("gcs", lp) == 20_000  # 50 Hz at most
    assert links.interval_us("api", lp) == 100_000  # the other link keeps its rate
    assert links.set_interval("gcs", lp, -1)[0] == mav.MAV_RESULT_ACCEPTED
    assert links.interval_us("gcs", lp) == -1
    assert links.set_interval("gcs", lp, 0)[0] == mav.MAV_RESULT_ACCEPTED
    assert links.interval_us("gcs", lp) == 100_000  # the default again
    hb = mav.MAVLINK_MSG_ID_HEARTBEAT
    assert links.set_interval("gcs", hb, -1) == (
        mav.MAV_RESULT_DENIED, "HEARTBEAT cannot be turned off"
    )  # fmt: skip
    assert links.set_interval("gcs", mav.MAVLINK_MSG_ID_PING, 1e5)[0] == mav.MAV_RESULT_UNSUPPORTED
    assert links.interval_us("gcs", mav.MAVLINK_MSG_ID_PING) == 0  # not a stream
    assert links.interval_us("gcs", mav.MAVLINK_MSG_ID_SYS_STATUS) == -1  # off
    assert not links.repeats_state("gcs", "LOCAL_POSITION_NED", 1)
    assert links.repeats_state("gcs", "LOCAL_POSITION_NED", 1)
    assert not links.repeats_state("api", "LOCAL_POSITION_NED", 1)
    assert not links.repeats_state("gcs", "LOCAL_POSITION_NED", 2)
    assert not links.repeats_state("gcs", "SYS_STATUS", 2) and not links.repeats_state(
        "gcs", "SYS_STATUS", 2
    )  # not a state message: every time


def test_drops_are_reported_per_link_after_a_batch_and_at_most_every_ten_seconds():
    reports = DropReports()
    counts = {"gcs": {"unsigned": 0, "replayed": 0}, "api": {"unsigned": 0}}
    assert reports.due(0.0, counts) == []
    counts["gcs"]["unsigned"] = 1
    assert reports.due(1.0, counts) == []  # the first drop: wait for the rest of a burst
    counts["gcs"]["replayed"] = 2
    assert reports.due(1.0 + DROPS_BATCH_S, counts) == [("gcs", "1 unsigned, 2 replayed")]
    assert reports.due(2.0, counts) == []  # told
    counts["api"]["unsigned"] = 1
    assert reports.due(3.0, counts) == []
    assert reports.due(5.0, counts) == []  # within DROPS_TEXT_S of the last report
    assert reports.due(1.5 + DROPS_TEXT_S, counts) == [("api", "1 unsigned")]


def test_pending_acks_answer_the_oldest_request_and_time_out_with_none():
    pending, results = PendingAcks(timeout_s=1.0), []
    pending.sent(400, 0.0, lambda r: results.append(("a", r)))
    pending.sent(400, 0.5, lambda r: results.append(("b", r)))
    pending.sent(176, 0.5, lambda r: results.append(("c", r)))
    pending.acked(511, 0)  # not asked: ignored
    pending.acked(400, mav.MAV_RESULT_DENIED)
    assert results == [("a", mav.MAV_RESULT_DENIED)]
    pending.expire(1.4)
    assert len(results) == 1  # none past its deadline yet
    pending.expire(1.6)
    assert results[1:] == [("b", None), ("c", None)]
    pending.acked(400, 0)  # a late answer: nobody waits
    assert len(results) == 3


def test_offboard_setpoints_keep_the_latest_and_send_a_target_once():
    sp = OffboardSetpoints(timeout_s=0.5)
    ned = mav.MAV_FRAME_LOCAL_NED
    assert sp.receive(mav.MAV_FRAME_BODY_NED, 0, (1, 2, -3), 0.0, True) == (
        SetpointIn.BAD_FRAME, None
    )  # fmt: skip
    assert sp.receive(ned, 0b111, (1, 2, -3), 0.0, True)[0] is SetpointIn.BAD_FRAME
    assert sp.receive(ned, 0, (1, float("nan"), -3), 0.0, True)[0] is SetpointIn.NOT_FINITE
    assert sp.latest_m is None and not sp.fresh(0.0)
    turn, target = sp.receive(ned, 0, (1.0, 2.0, -3.0), 1.0, False)
    assert turn is SetpointIn.HELD and target == pytest.approx([1.0, -2.0, 3.0])  # z up
    assert sp.fresh(1.5) and not sp.fresh(1.6)
    assert sp.receive(ned, 0, (1.0, 2.0, -3.0), 2.0, True)[0] is SetpointIn.MOVE
    msg = sp.target_message(target, 1, 1)
    assert (msg.x, msg.y, msg.z, msg.type_mask) == (1.0, 2.0, -3.0, 0b110111111000)
    assert sp.receive(ned, 0, (1.0, 2.0005, -3.0), 2.1, True)[0] is SetpointIn.SAME
    assert sp.receive(ned, 0, (1.0, 2.01, -3.0), 2.2, True)[0] is SetpointIn.MOVE


def test_a_repeated_text_goes_out_at_most_once_a_second_per_key():
    limit = RepeatLimit()
    assert limit.allow("a", 0.0) and not limit.allow("a", 0.5) and limit.allow("b", 0.5)
    assert limit.allow("a", TEXT_MIN_INTERVAL_S)


def test_setup_signing_takes_a_key_only_from_this_machine_and_stores_it(tmp_path):
    key = bytes(range(1, 33))
    remote = udp_signing.setup_signing(tmp_path, "gcs", key, False, True)
    assert remote.refused and remote.key == "setup-signing-remote" and not remote.rekey
    zero = udp_signing.setup_signing(tmp_path, "gcs", bytes(32), True, True)
    assert zero.refused and "no key" in zero.text
    assert udp_signing.setup_signing(None, "gcs", key, True, True).refused  # no key ring
    assert not list(tmp_path.iterdir())  # nothing stored by a refusal
    off = udp_signing.setup_signing(tmp_path, "api", key, True, False)
    assert (
        not off.refused
        and not off.rekey
        and off.text == "api link: key stored; signing is off here"
    )
    on = udp_signing.setup_signing(tmp_path, "gcs", key, True, True)
    assert on.rekey and on.text == "gcs link: new signing key"
    assert on.stored == udp_signing.key_file(tmp_path, "gcs")
    assert udp_signing.load_key(tmp_path, "gcs")[0] == key
