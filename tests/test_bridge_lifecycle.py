"""The bridge's mission lifecycle (bridge/lifecycle.py) on its own: events in, effects out, no
bus, no sockets, sim times passed in."""

from __future__ import annotations

import numpy as np

from bridge import auto_modes, px4
from bridge.lifecycle import AutoStep, Lifecycle, MissionCurrent
from bridge.mission_plan import TimedPlan
from messages.dialect import mavlink as mav
from messages.vocabulary import Mode

SLACK_S = 0.4
P0, P1 = np.array([1.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0])
REACH_M = 0.4


def plan(land_at_end: bool = True) -> TimedPlan:
    """Two client items, due 5 s and 10 s into a 10 s reference."""
    return TimedPlan(
        times_s=np.array([0.0, 10.0]),
        positions_m=np.array([P0, P1]),
        velocities_m_s=np.zeros((2, 3)),
        item_time_s={0: 5.0, 1: 10.0},
        item_position_m={0: P0, 1: P1},
        radius_m={0: 0.2, 1: 0.2},
        land_at_end=land_at_end,
    )


def report(life: Lifecycle, armed: bool, mode: int, t_s: float | None, payload=P0) -> AutoStep:
    return life.fc_report(armed, mode, t_s, 0.0 if t_s is None else t_s, payload, REACH_M).step


def test_a_mission_selected_disarmed_starts_on_arming_and_lands_once_complete():
    life = Lifecycle(SLACK_S)
    life.fc_report(False, Mode.STANDBY, 1.0, 1.0, P0, REACH_M)
    life.mission_started(plan(), 2, 0, now_s=1.0)
    assert life.mission_selected and life.reported_mode() == px4.MISSION  # shown before arming
    assert life.mission_current(2).state == mav.MISSION_STATE_NOT_STARTED
    assert life.progress(100.0, P1).reached == ()  # not flown yet: no progress
    life.fc_report(True, Mode.STANDBY, None, now_s=20.0, payload_m=P0, reach_m=REACH_M)
    assert not life.mission_selected and life.running is not None and life.running.t0_s == 20.0
    assert life.mission_current(2).state == mav.MISSION_STATE_ACTIVE
    early = life.progress(24.0, P0)  # item 0 is due 5 s in
    assert early.reached == () and not early.changed
    first = life.progress(25.5, P0)
    assert first.reached == (0,) and first.changed and not first.land
    assert life.mission_current(2).seq == 1
    done = life.progress(31.0, P1)
    assert done.reached == (1,) and done.land and life.resume_seq == 0
    assert life.mission_current(2).state == mav.MISSION_STATE_COMPLETE
    assert not life.progress(32.0, P1).land  # the final LAND goes to the fc once


def test_leaving_a_mission_early_pauses_it_and_near_its_end_does_not():
    for left_at_s, paused in ((3.0, True), (10.0 - SLACK_S / 2, False)):
        life = Lifecycle(SLACK_S)
        report(life, True, Mode.HOLD, 0.0)
        life.mission_started(plan(), 2, 0, now_s=0.0)
        assert life.mode == Mode.MISSION and life.flying_mission
        report(life, True, Mode.MISSION, 0.1)
        assert life.progress(5.5, P0).reached == (0,)
        report(life, True, Mode.HOLD, left_at_s)
        assert life.running is not None and life.running.paused is paused
        if paused:
            assert life.resume_seq == 1 and not life.flying_mission
            assert life.mission_current(2) == MissionCurrent(1, 2, mav.MISSION_STATE_PAUSED)
            assert life.progress(10.5, P1).reached == ()  # a paused mission makes no progress


def test_a_status_from_before_the_start_and_someone_elses_start():
    life = Lifecycle(SLACK_S)
    report(life, True, Mode.HOLD, 0.0)
    life.mission_started(plan(), 2, 0, now_s=5.0)
    report(life, True, Mode.HOLD, 4.9)  # stamped before the start: not a pause
    assert life.running is not None and not life.running.paused
    # selected disarmed, and the fc switched to MISSION by another's arming: t0 from the status
    other = Lifecycle(SLACK_S)
    other.mission_started(plan(), 2, 0, now_s=0.0)
    other.mission_selected = False  # e.g. a HOLD cleared the selection, then a GCS started it
    report(other, False, Mode.MISSION, 7.0)
    assert other.running is not None and other.running.t0_s == 7.0


def test_disarming_pauses_the_mission_and_ends_offboard_land_and_auto():
    life = Lifecycle(SLACK_S)
    report(life, True, Mode.HOLD, 0.0)
    life.mission_started(plan(), 2, 0, now_s=0.0)
    life.offboard_started()
    life.command_accepted(mav.MAV_CMD_NAV_LAND, (0.0,) * 7)
    assert life.landing and not life.offboard
    life.auto_started(auto_modes.takeoff(P0, 2.5, np.zeros(3)))
    report(life, False, Mode.STANDBY, None)
    assert not (life.offboard or life.landing) and life.auto is None
    assert life.running is not None and life.running.paused


def test_a_hold_clears_the_selection_and_a_go_to_leaves_the_mission():
    life = Lifecycle(SLACK_S)
    life.mission_started(plan(), 2, 0, now_s=0.0)
    life.command_accepted(mav.MAV_CMD_DO_SET_MODE, (1.0, float(Mode.HOLD), 0, 0, 0, 0, 0))
    assert not life.mission_selected and life.reported_mode() == px4.LOITER
    report(life, True, Mode.HOLD, 1.0)
    life.mission_started(plan(), 2, 1, now_s=1.0)
    assert life.resume_seq == 1
    life.setpoint_sent()
    assert life.running is not None and life.running.paused and life.resume_seq == 1


def test_an_rtl_steps_through_its_go_tos_then_lands_and_a_takeoff_ends_in_loiter():
    life = Lifecycle(SLACK_S)
    report(life, True, Mode.HOLD, 0.0)
    rtl = auto_modes.return_to_launch(np.array([2.0, 1.0, 1.0]), 3.0, np.zeros(3))
    assert len(rtl.targets) == 2
    life.auto_started(rtl)
    report(life, True, Mode.GOTO, 0.5)
    assert life.reported_mode() == px4.RTL
    assert report(life, True, Mode.HOLD, 3.0, payload=rtl.targets[0]) == AutoStep.NEXT
    assert life.auto is rtl and rtl.step == 1
    report(life, True, Mode.GOTO, 3.5)
    assert report(life, True, Mode.HOLD, 9.0, payload=rtl.targets[1]) == AutoStep.LAND
    assert life.auto is rtl  # reported AUTO.RTL until disarmed
    short = Lifecycle(SLACK_S)
    report(short, True, Mode.GOTO, 0.0)
    short.auto_started(auto_modes.takeoff(P0, 2.5, np.zeros(3)))
    got = short.fc_report(True, Mode.HOLD, 1.0, 1.0, P0, REACH_M)  # still at the start
    assert got.step == AutoStep.SHORT and got.sequence is not None and short.auto is None
    up = Lifecycle(SLACK_S)
    report(up, True, Mode.GOTO, 0.0)
    takeoff = auto_modes.takeoff(P0, 2.5, np.zeros(3))
    up.auto_started(takeoff)
    assert report(up, True, Mode.HOLD, 4.0, payload=takeoff.targets[0]) == AutoStep.NONE
    assert up.auto is None and up.reported_mode() == px4.LOITER


def test_a_status_older_than_the_mode_a_heartbeat_reported_does_not_end_an_auto_step():
    """The fc's HEARTBEAT (at once on a change) and its timed status travel on two keys: a
    status from the tick before the GOTO may come after the HEARTBEAT that reported it."""
    life = Lifecycle(SLACK_S)
    report(life, True, Mode.HOLD, 0.0)
    rtl = auto_modes.return_to_launch(np.array([2.0, 1.0, 1.0]), 3.0, np.zeros(3))
    life.auto_started(rtl)
    heartbeat = life.fc_report(True, Mode.GOTO, None, now_s=5.05, payload_m=P0, reach_m=REACH_M)
    assert heartbeat.step == AutoStep.NONE and life.mode == Mode.GOTO
    stale = life.fc_report(True, Mode.HOLD, 5.0, now_s=5.06, payload_m=P0, reach_m=REACH_M)
    assert stale.step == AutoStep.NONE and life.auto is rtl and life.mode == Mode.GOTO
    assert life.reported_mode() == px4.RTL
    ended = life.fc_report(True, Mode.HOLD, 8.0, now_s=8.0, payload_m=P0, reach_m=REACH_M)
    assert ended.step == AutoStep.SHORT  # a later HOLD away from the target does end it
