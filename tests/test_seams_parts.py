"""The pure parts behind the node shells (issue 15): no bus, no processes.

messages.state (the one TANDEM_SIM_STATE encode/decode), flight.laws (laws own their horizon),
flight.run's wire-capacity check, flight.node.predicted_path, flight.failsafes,
flight.commands, flight.rt_schedule, sim.commands, sim.pacing, ground.summary's end-of-flight
rule and summary.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.bounds import load_bounds
from common.config import ConfigError
from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.commander import Commander
from flight.commands import (
    FORCE_DISARM_MAGIC,
    Arm,
    Disarm,
    Hold,
    Refusal,
    SetController,
    StartMission,
    VehicleContext,
    decode_command,
    execute,
)
from flight.config import load_controller_config
from flight.failsafes import ESTIMATOR, GCS_LOST, STATE_LOST, Failsafes, link_checks
from flight.fc_messages import predicted_path
from flight.fence_guard import FenceGuard
from flight.horizon import reference_horizon
from flight.laws import build_laws
from flight.linearize import discrete_model
from flight.model import X_INDEX, X_PAYLOAD_POS
from flight.mpc import ControlResult
from flight.reference import MissionReference
from flight.rt_schedule import CommandSchedule, advance_timer, lockstep_answer
from flight.run import check_wire_capacity
from ground.flight_result import Result
from ground.summary import FlightWindow, TickRow, flight_summary
from messages.dialect import CONTROLLER_IDS, CONTROLLER_NAMES, PRED_POINTS
from messages.dialect import mavlink as mav
from messages.state import (
    SimStateArrays,
    SimStateColumns,
    decode_sim_state,
    decode_sim_state_columns,
    encode_sim_state,
)
from messages.vocabulary import Mode
from sim.commands import (
    ARMED_FLAG,
    MessageRequest,
    ResetRequest,
    accept_command,
    decode_sim_command,
)
from sim.pacing import LockstepPacer, PendingCommands, late_report_due

VEHICLE = load_vehicle()
TIMING = load_timing()
CFG = load_controller_config()
DM = discrete_model(VEHICLE, TIMING.control_period_s)
LAWS = build_laws(DM, CFG, VEHICLE)
RNG = np.random.default_rng(15)


def sim_state(time_usec=1_200_000, status=mav.TANDEM_SIM_STATUS_RUNNING, taut=(True, False)):
    return SimStateArrays(
        time_usec=time_usec,
        tick=6,
        quad_pos=RNG.normal(size=(2, 3)),
        quad_vel=RNG.normal(size=(2, 3)),
        quad_q=RNG.normal(size=(2, 4)),
        quad_rates=RNG.normal(size=(2, 3)),
        payload_pos=RNG.normal(size=3),
        payload_vel=RNG.normal(size=3),
        cable_tension=RNG.uniform(0, 5, size=2),
        cable_taut=np.array(taut),
        rotor_speed=RNG.uniform(0, 700, size=8),
        sim_status=status,
    )


# ------------------------------------------------------------------ messages.state
def test_sim_state_survives_the_wire_to_float32():
    s = sim_state()
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=2)
    frame = encode_sim_state(s).pack(codec)
    back = decode_sim_state(codec.parse_char(frame))
    assert back.time_usec == s.time_usec and back.time_s == pytest.approx(1.2)
    assert back.tick == 6 and back.sim_status == s.sim_status
    assert back.cable_taut.tolist() == [True, False]
    for name in ("quad_pos", "quad_vel", "quad_q", "quad_rates", "payload_pos", "rotor_speed"):
        want = np.asarray(getattr(s, name), np.float32).astype(float)
        np.testing.assert_array_equal(getattr(back, name), want, err_msg=name)
        assert getattr(back, name).shape == getattr(s, name).shape


def test_many_states_decode_by_column_as_each_decodes_alone():
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=2)
    pairs = ((0, (True, True)), (10_000, (False, True)), (20, (True, False)))
    states = [sim_state(us, taut=taut) for us, taut in pairs]
    msgs = [codec.parse_char(encode_sim_state(s).pack(codec)) for s in states]
    columns = decode_sim_state_columns(msgs)
    assert len(columns) == 3 and columns.quad_q.shape == (3, 2, 4)
    for k, msg in enumerate(msgs):
        alone, row = decode_sim_state(msg), columns.row(k)
        for f in dataclasses.fields(SimStateArrays):
            a, b = getattr(alone, f.name), getattr(row, f.name)
            assert type(a) is type(b), f.name
            np.testing.assert_array_equal(a, b, err_msg=f.name)
            assert np.shape(a) == np.shape(b) and np.asarray(a).dtype == np.asarray(b).dtype
    later = columns.take(columns.time_usec >= 20)
    assert later.time_usec.tolist() == [10_000, 20] and later.cable_taut.tolist() == [
        [False, True],
        [True, False],
    ]
    with pytest.raises(ValueError):  # read only: a consumer cannot change another's state
        columns.payload_pos[0, 0] = 1.0
    assert len(SimStateColumns.of([])) == 0


# ------------------------------------------------------------------------ laws
def test_the_mpc_law_builds_its_own_horizon_on_its_own_grid():
    law = LAWS["mpc"]
    assert law.horizon_steps == CFG.horizon and law.period_s == TIMING.control_period_s

    def reference(t):
        return np.array([np.cos(t), np.sin(t), 0.1 * t]), np.array([-np.sin(t), np.cos(t), 0.1])

    x = DM.trim.x + RNG.normal(scale=1e-3, size=26)
    got = build_laws(DM, CFG, VEHICLE)["mpc"].control(x, reference, 3.0, DM.trim.u)
    x_ref = reference_horizon(reference, 3.0, CFG.horizon, TIMING.control_period_s, DM.trim.x)
    # a fresh law each (an offset-free law's observer remembers its calls)
    want = build_laws(DM, CFG, VEHICLE)["mpc"].mpc.solve(x, x_ref, DM.trim.u)
    np.testing.assert_allclose(got.u, want.u, rtol=0, atol=1e-9)
    assert got.predicted_states.shape == (CFG.horizon + 1, 26)
    # row k of the reference is the trajectory k periods ahead
    np.testing.assert_allclose(x_ref[4, X_PAYLOAD_POS], reference(3.0 + 4 * 0.2)[0])


def test_the_lqr_law_flies_the_reference_at_the_tick_time():
    law = LAWS["lqr"]
    assert law.horizon_steps == 0 and set(LAWS) == set(CONTROLLER_IDS)
    target = np.array([0.0, 0.0, 0.01])
    r = law.control(DM.trim.x, lambda t: (target * (t == 2.0), np.zeros(3)), 2.0, DM.trim.u)
    np.testing.assert_allclose(
        r.u, DM.trim.u + law.lqr.K[:, X_INDEX["z_p"]] * 0.01, rtol=0, atol=1e-9
    )
    assert r.predicted_states is None and r.qp_status == "not_run"


def test_a_horizon_the_wire_cannot_carry_is_refused_at_start():
    check_wire_capacity(LAWS)  # N = 10 fits
    long = build_laws(DM, dataclasses.replace(CFG, horizon=PRED_POINTS), VEHICLE)
    with pytest.raises(ConfigError, match="controller.toml: horizon: 16 .* <= 15"):
        check_wire_capacity(long)


def test_the_published_prediction_is_padded_to_the_wire_and_never_truncated():
    states = np.zeros((11, 26))
    states[:, X_PAYLOAD_POS] = np.arange(33).reshape(11, 3)
    result = ControlResult(np.zeros(8), states, "solved", False, "x", 0.0, 0.0, 0.0, 1)
    pred, n = predicted_path(result)
    assert n == 10 and pred.shape == (3, PRED_POINTS)
    np.testing.assert_array_equal(pred[:, 10], [30, 31, 32])
    assert not pred[:, 11:].any()
    assert predicted_path(None)[1] == 0
    too_long = dataclasses.replace(result, predicted_states=np.zeros((PRED_POINTS + 1, 26)))
    with pytest.raises(ValueError, match="exceeds"):
        predicted_path(too_long)


# ------------------------------------------------------------------- failsafes
def test_failsafes_report_edges_only():
    fs, changed = Failsafes().set(ESTIMATOR, True)
    assert changed and fs.has(ESTIMATOR) and fs.bits == ESTIMATOR and fs
    same, changed = fs.set(ESTIMATOR, True)
    assert not changed and same == fs
    cleared, changed = fs.set(ESTIMATOR, False)
    assert changed and not cleared


def test_link_checks_raise_state_lost_only_when_armed_and_gcs_lost_only_after_a_gcs():
    args = dict(state_timeout_s=0.4, gcs_timeout_s=3.0)
    fs, raised = link_checks(Failsafes(), 10.0, False, 1.0, None, **args)
    assert raised == [] and not fs  # disarmed: a quiet sim is no failsafe; no GCS ever heard
    fs, raised = link_checks(Failsafes(), 10.0, True, 9.5, 6.5, **args)
    assert raised == [STATE_LOST, GCS_LOST] and fs.bits == STATE_LOST | GCS_LOST
    fs, raised = link_checks(fs, 11.0, True, 9.5, 6.5, **args)
    assert raised == [] and fs.bits == STATE_LOST | GCS_LOST  # raised once
    _, raised = link_checks(Failsafes(), 10.0, True, 9.7, 7.5, **args)
    assert raised == []


# -------------------------------------------------------------------- commands
def command_long(command, *params, target=(1, 1)):
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return mav.MAVLink_command_long_message(*target, command, 0, *p)


@pytest.mark.parametrize(
    ("msg", "want"),
    [
        (command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), Arm()),
        (command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0), Disarm(force=False)),
        (command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM_MAGIC), Disarm(True)),
        (command_long(mav.MAV_CMD_DO_SET_MODE, 1, Mode.HOLD), Hold()),
        (command_long(mav.MAV_CMD_DO_SET_MODE, 1, Mode.MISSION), StartMission()),
        (command_long(mav.MAV_CMD_MISSION_START), StartMission()),
        (command_long(mav.MAV_CMD_TANDEM_SET_CONTROLLER, CONTROLLER_IDS["lqr"]), SetController("lqr")),
        (command_long(mav.MAV_CMD_DO_SET_MODE, 1, 7), Refusal(mav.MAV_RESULT_DENIED, "mode 7 cannot be selected")),
        (command_long(mav.MAV_CMD_TANDEM_SET_CONTROLLER, 99), Refusal(mav.MAV_RESULT_DENIED, "unknown controller 99.0")),
        (command_long(mav.MAV_CMD_DO_SET_MODE, 1, float("nan")), Refusal(mav.MAV_RESULT_DENIED, "command with non-finite parameters refused")),
        (command_long(mav.MAV_CMD_DO_SET_SERVO, 1, 1500), Refusal(mav.MAV_RESULT_UNSUPPORTED)),
        (command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1)), None),
        (command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 0)), Arm()),
    ],
)  # fmt: skip
def test_command_long_decodes_to_one_request_or_refusal(msg, want):
    assert decode_command(msg, 1, 1, LAWS) == want


FENCE = FenceGuard(2, 0.0, 0.0, None)  # no zones uploaded: nothing refused


def context(**kw):
    base = dict(payload_pos=np.zeros(3), t_s=0.0, live_state=True, airborne=False, controller="mpc")
    return VehicleContext(**{**base, **kw})


def test_arming_needs_a_live_state_and_a_forced_disarm_in_flight_cuts_the_motors():
    c = Commander(0.2)
    out = execute(Arm(), c, FENCE, context(live_state=False))
    assert out.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and not c.armed
    out = execute(Arm(), c, FENCE, context())
    assert out.result == mav.MAV_RESULT_ACCEPTED and c.armed and out.motors_off_output is False
    out = execute(Disarm(force=False), c, FENCE, context(airborne=True))
    assert out.result == mav.MAV_RESULT_DENIED and c.armed and out.motors_off_output is None
    out = execute(Disarm(force=True), c, FENCE, context(airborne=True))
    assert out.result == mav.MAV_RESULT_ACCEPTED and not c.armed and out.motors_off_output


def test_mission_start_and_controller_switch_outcomes():
    c = Commander(0.2)
    assert (
        execute(StartMission(), c, FENCE, context()).result == mav.MAV_RESULT_DENIED
    )  # no mission
    t = np.array([0.0, 1.0])
    c.set_mission(MissionReference(t, np.zeros((2, 3)), np.zeros((2, 3))), 0.0)
    out = execute(StartMission(), c, FENCE, context())
    assert out.result == mav.MAV_RESULT_ACCEPTED and "starts on arm" in out.text
    assert execute(SetController("mpc"), c, FENCE, context()).controller is None  # already flying
    out = execute(SetController("lqr"), c, FENCE, context())
    assert out.controller == "lqr" and out.text == "controller LQR"
    assert CONTROLLER_NAMES[CONTROLLER_IDS["lqr"]] == "lqr"


def test_land_flies_back_to_the_start_pose_at_goto_speed_then_disarms_and_asks_to_park():
    c = Commander(0.2)
    home, here = np.array([0.0, 0.0, 1.0]), np.array([0.3, -0.4, 1.0])  # 0.5 m away
    assert c.land(home, here, 0.0).denied  # disarmed: nothing to land
    c.arm(here, 0.0)
    assert c.land(None, here, 0.0).denied  # the initial pose never seen
    verdict = c.land(home, here, 10.0)
    assert verdict.accepted and c.mode == Mode.GOTO and c.landing
    duration = c.reference.duration_s
    assert duration == pytest.approx(0.5 / 0.2, rel=0.05)  # the mean go-to speed
    start, _ = c.reference_sample(10.0)(10.0)
    end, v_end = c.reference_sample(10.0)(10.0 + duration)
    np.testing.assert_allclose(start, here, atol=1e-12)
    np.testing.assert_allclose(end, home, atol=1e-12)
    np.testing.assert_allclose(v_end, 0.0, atol=1e-9)  # arrives at rest
    assert c.on_tick(home, 10.0 + duration / 2) is None and c.armed  # still on the way
    change = c.on_tick(home, 10.0 + duration)
    assert "LAND complete" in change.text and not c.armed and c.mode == Mode.STANDBY
    assert change.park and not c.landing
    # a landing interrupted by a hold is no longer a landing: it never disarms by itself
    c.arm(here, 20.0)
    c.land(home, here, 20.0)
    c.hold(here, 21.0)
    assert c.mode == Mode.HOLD and not c.landing
    assert c.on_tick(here, 40.0) is None and c.armed


# ----------------------------------------------------------------- rt_schedule
def test_lockstep_answers_each_new_state_once_and_resends_when_paused():
    running, paused = mav.TANDEM_SIM_STATUS_RUNNING, mav.TANDEM_SIM_STATUS_PAUSED
    assert lockstep_answer(200, running, 0, 0, armed=True) == "tick"
    assert lockstep_answer(200, running, 200, 200, armed=True) is None
    assert lockstep_answer(200, paused, 200, 200, armed=True) == "resend"
    assert lockstep_answer(200, paused, 200, 200, armed=False) is None
    # a re-published waiting state: ticked once disarmed, again once armed
    assert lockstep_answer(0, 0, None, 0, armed=False) is None
    assert lockstep_answer(0, 0, None, 0, armed=True) == "tick"


def test_the_timer_is_schedule_anchored_and_counts_overruns():
    assert advance_timer(1.0, 1.1, 0.2) == (1.2, 0)
    nxt, skipped = advance_timer(1.0, 1.65, 0.2)
    assert skipped == 3 and nxt == pytest.approx(1.8)
    assert advance_timer(1.0, 1.1, 0.2, rephase_at_s=1.15) == (1.15, 0)


def linear_predict(x, u, duration_s):
    return x + u * duration_s  # closed form to check the replay against


def test_real_time_commands_sit_on_the_grid_with_the_minimum_lead():
    sched = CommandSchedule(0.2, 0.08, linear_predict)
    first = sched.plan(0, t_rx_s=10.0, sim_waiting=True, armed=True)
    assert first.apply_us == 0 and first.deadline_s == pytest.approx(10.2)
    assert first.rephase_at_s is not None and first.missed == 0
    sched.record(0, np.ones(1), 0)
    sched.observe_state(20_000, 0)
    assert sched.state_interval_s == pytest.approx(0.02)
    on_grid = sched.plan(100_000, 10.1, sim_waiting=False, armed=True)
    assert on_grid.apply_us == 200_000 and on_grid.missed == 0 and on_grid.rephase_at_s is None
    assert on_grid.deadline_s == pytest.approx(10.2)
    late = sched.plan(150_000, 10.15, sim_waiting=False, armed=True)  # 50 ms lead < 80 ms
    assert late.apply_us == 400_000 and late.missed == 1 and late.rephase_at_s is not None
    sched.record(200_000, 2 * np.ones(1), 100_000)
    stalled = sched.plan(100_000, 10.5, sim_waiting=False, armed=True)  # lead grew by a stall
    assert stalled.apply_us == 200_000 and stalled.rephase_at_s is not None


def test_the_predictor_replays_the_commands_the_sim_holds():
    sched = CommandSchedule(0.2, 0.08, linear_predict)
    sched.record(0, np.array([1.0]), 0)
    sched.record(200_000, np.array([3.0]), 0)
    # from 0.1 s to 0.3 s: 0.1 s at 1, then 0.1 s at 3
    np.testing.assert_allclose(sched.predict_to(np.zeros(1), 100_000, 300_000), [0.4])
    sched.record(2_000_000, np.array([5.0]), 1_500_000)  # forgets commands > 1 s old
    assert [c.time_usec for c in sched.sent] == [2_000_000]


# ---------------------------------------------------------------------- sim
def test_the_sim_acts_on_armed_commands_and_counts_unusable_ones():
    waiting, running = mav.TANDEM_SIM_STATUS_WAITING, mav.TANDEM_SIM_STATUS_RUNNING
    half = [0.5] * 8 + [0.0] * 8
    assert accept_command(waiting, half, 0, 700.0).rotor_speed is None  # disarmed, not started
    # armed, but answering a state from before a reset: never starts the parked physics
    stale = accept_command(waiting, half, ARMED_FLAG, 700.0, stamped_now=False)
    assert stale.rotor_speed is None and stale.stale and not stale.rejected
    assert accept_command(running, half, ARMED_FLAG, 700.0, stamped_now=False).rotor_speed.any()
    np.testing.assert_allclose(accept_command(waiting, half, ARMED_FLAG, 700.0).rotor_speed, 350)
    assert not accept_command(running, half, 0, 700.0).rotor_speed.any()  # motors off
    assert accept_command(running, [1.1] + half[1:], ARMED_FLAG, 700.0).rejected
    assert accept_command(running, [float("nan")] + half[1:], ARMED_FLAG, 700.0).rejected
    assert (
        accept_command(mav.TANDEM_SIM_STATUS_DIVERGED, half, ARMED_FLAG, 700.0).rotor_speed is None
    )
    np.testing.assert_allclose(
        accept_command(running, [1.0 + 1e-7] * 8, ARMED_FLAG, 700.0).rotor_speed, 700
    )


def test_the_sim_takes_reset_and_message_requests_addressed_to_it_only():
    def sent(command, target, param1=0.0):
        msg = command_long(command, param1, target=target)
        msg._header = mav.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
        return msg

    sim = (1, 2)
    assert decode_sim_command(sent(mav.MAV_CMD_TANDEM_RESET, sim), *sim) == ResetRequest((255, 190))
    plant = mav.MAVLINK_MSG_ID_TANDEM_PLANT
    assert decode_sim_command(sent(mav.MAV_CMD_REQUEST_MESSAGE, sim, plant), *sim) == (
        MessageRequest(plant, (255, 190))
    )
    assert decode_sim_command(sent(mav.MAV_CMD_TANDEM_RESET, (1, 1)), *sim) is None  # the fc's
    assert decode_sim_command(sent(mav.MAV_CMD_TANDEM_RESET, (1, 0)), *sim) is None  # exact only
    assert decode_sim_command(sent(mav.MAV_CMD_COMPONENT_ARM_DISARM, sim, 1), *sim) is None


def test_lockstep_pacing_follows_the_speed_factor_and_reanchors_after_a_pause():
    pacer = LockstepPacer(2.0)
    pacer.step_started(100.0, 0.0)
    assert pacer.delay_s(100.05, 0.2) == pytest.approx(0.05)  # 0.2 s sim at 2x = 0.1 s wall
    assert pacer.delay_s(100.5, 0.4) == 0.0  # behind: no wait
    pacer.reanchor()
    pacer.step_started(200.0, 5.0)
    assert pacer.delay_s(200.0, 5.2) == pytest.approx(0.1)  # no catch-up for the pause
    assert LockstepPacer(0.0).delay_s(0.0, 10.0) == 0.0


def test_the_lockstep_state_gap_allows_for_the_slower_pace():
    """The fc's STATE_LOST timeout counts ticks of this gap: a slow-motion or slowly idling
    lockstep stack holds each state for control_period_s / pace, and that is not a lost sim."""
    timing = load_timing()  # 0.2 s period, missions flat out, idle at real time
    assert timing.lockstep_state_gap_s() == pytest.approx(0.2)
    slow = dataclasses.replace(timing, speed_factor=0.25)
    assert slow.lockstep_state_gap_s() == pytest.approx(0.8)
    assert slow.lockstep_state_gap_s(mission=True) == pytest.approx(0.8)
    assert slow.lockstep_state_gap_s(mission=False) == pytest.approx(0.2)
    idling = dataclasses.replace(timing, idle_speed_factor=0.05)
    assert idling.lockstep_state_gap_s() == pytest.approx(4.0)
    assert idling.lockstep_state_gap_s(mission=True) == pytest.approx(0.2)  # flies flat out
    fast = dataclasses.replace(timing, speed_factor=4.0, idle_speed_factor=0.0)
    assert fast.lockstep_state_gap_s() == pytest.approx(0.2)  # never under one period
    assert timing.overridden("realtime", 0.5).mode == "realtime"
    assert timing.overridden(None, 0.5).speed_factor == 0.5
    assert timing.overridden() == timing
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="--speed"):
            timing.overridden(None, bad)


def test_real_time_commands_wait_for_their_time_and_late_ones_are_counted():
    q = PendingCommands()
    q.add(400, np.full(8, 2.0), now_us=0, first=True)  # the first starts the physics now
    q.add(400, np.full(8, 4.0), now_us=0, first=False)
    q.add(200, np.full(8, 3.0), now_us=0, first=False)
    assert [(t, o[0], late) for t, o, late in q.due(0)] == [(0, 2.0, False)]
    assert list(q.due(100)) == []
    assert [(t, late) for t, _, late in q.due(500)] == [(200, True), (400, True)]
    assert q.late == 2
    assert [n for n in range(1, 301) if late_report_due(n)] == [1, 10, 100, 200, 300]


# -------------------------------------------------------------- ground.summary
def tick(us, mode=mav.TANDEM_MODE_MISSION, controller=mav.TANDEM_CONTROLLER_MPC):
    return TickRow(us, mode, controller, mav.TANDEM_QP_STATUS_SOLVED, np.zeros(3), 1e-3, 0.01, 0)


def test_the_flight_ends_at_the_first_tick_out_of_mission_or_the_first_divergence():
    w = FlightWindow()
    assert not w.on_tick(tick(0, mode=mav.TANDEM_MODE_STANDBY))  # before the flight
    assert not w.on_tick(tick(0)) and not w.on_tick(tick(200_000))
    assert w.on_tick(tick(400_000, mode=mav.TANDEM_MODE_HOLD)) and w.ended
    assert not w.on_tick(tick(300_000))  # a late MISSION tick still belongs to the flight
    assert [t.time_usec for t in w.ticks] == [0, 200_000, 300_000]
    d = FlightWindow()
    assert not d.on_state(200_000, mav.TANDEM_SIM_STATUS_RUNNING)
    assert d.on_state(340_000, mav.TANDEM_SIM_STATUS_DIVERGED) and d.diverged_us == 340_000
    assert not d.on_state(360_000, mav.TANDEM_SIM_STATUS_DIVERGED)  # the first one counts
    assert d.start_us == 340_000


def test_the_summary_joins_ticks_with_their_states_and_names_the_flying_law():
    w = FlightWindow()
    for us in (1_000_000, 1_200_000, 1_400_000):
        w.on_tick(tick(us, controller=mav.TANDEM_CONTROLLER_LQR))
    w.on_state(1_500_000, mav.TANDEM_SIM_STATUS_DIVERGED)
    states = SimStateColumns.of([sim_state(us) for us in (1_000_000, 1_400_000)])  # no 1.2 s
    s = flight_summary(
        w,
        states,
        reason="tilt",
        trajectory="spiral",
        controller="mpc",
        duration_s=6.0,
        bounds=load_bounds(),
        wall_s=1.0,
        recording=None,
    )
    assert s.ticks == 2 and s.sim_s == pytest.approx(0.4)
    assert s.result == Result.DIVERGED and s.diverged_at_s == pytest.approx(0.5)
    assert s.controller == "lqr" and s.reason == "tilt"
