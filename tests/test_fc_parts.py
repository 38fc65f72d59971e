"""The pure parts of tandem-fc's tick (issue 23: a thin shell over them), each driven without a
bus: which plan answers a state (flight.plan_book), what a state means (flight.state_intake),
when the periodic frames are due (flight.announcer), the outbound frames
(flight.fc_messages), the fence each tick (flight.fence_guard.watch), the reference sampled
once per instant (flight.horizon.SampledReference), the laws' side of a tick
(flight.pilot), go-to setpoints (flight.setpoint), the link failsafes (flight.failsafes,
flight.link_watch), the vehicle view (flight.vehicle_view) and the texts' rate limit
(flight.effects.Speaker)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.announcer import Announcer, Due
from flight.commander import Commander
from flight.commands import (
    Arm,
    RequestStatus,
    SetGeofence,
    StartMission,
    VehicleContext,
    decode_command,
    execute,
)
from flight.config import load_controller_config
from flight.effects import Speaker, info, refusal
from flight.failsafes import (
    GCS_LOST,
    STATE_LATE,
    STATE_LOST,
    Failsafes,
    link_alarms,
    state_age_check,
)
from flight.fc_messages import (
    TickReport,
    actuator_controls,
    controller_status,
    heartbeat,
    park_request,
)
from flight.fence_guard import mission_refusal, upload, watch
from flight.horizon import SampledReference, reference_horizon
from flight.laws import build_laws
from flight.linearize import discrete_model
from flight.link_watch import watch_links
from flight.mpc import ControlResult
from flight.pilot import Pilot
from flight.plan_book import Plan, PlanBook
from flight.reference import GotoReference, HoldReference, MissionReference, Shifted
from flight.rt_schedule import Command, CommandSchedule
from flight.setpoint import fly_to
from flight.state_intake import ReceivedState, arrival, state_clock
from flight.vehicle_view import VehicleView
from messages import keys
from messages.dialect import mavlink as mav
from messages.drops import DROPS_PERIOD_S
from messages.fence import encode_zones
from messages.state import decode_sim_state, encode_bodies
from messages.vocabulary import Mode
from sim.config import load_sim_config
from sim.plant import Plant
from tests.test_geofence import HOLE, SQUARE, _guard

ACT_US, PERIOD_US = 10_000, 200_000
STATE = decode_sim_state(  # the parked state as the fc decodes it
    encode_bodies(
        Plant(load_vehicle(), load_sim_config()).state(), 0, 0, mav.TANDEM_SIM_STATUS_WAITING
    )
)
X = np.linspace(0.1, 2.6, 26)


class FakeInner:
    """An inner loop's interface, recording what it is asked."""

    steps = PERIOD_US // ACT_US

    def __init__(self):
        self.active, self.started, self.mean, self.refs = False, [], None, []

    def start_tick(self, x_tick, u, disturbance, x=None):
        self.active = True
        self.started.append((x_tick, u, x))
        return u + 1.0

    def command(self, x, step, x_ref=None):
        self.refs.append(x_ref)
        return np.full(8, float(step))

    def nominal(self, step):  # the plan's: 100 per plan started, plus the step
        return np.full(26, 100.0 * len(self.started) + step)

    def clear(self):
        self.active = False

    def plan_state(self, x):
        return x + 0.5

    def applied_mean(self):
        return self.mean


class FakeLaw:
    """A control law's interface: 500 rad/s on every rotor, the horizon sampled as a law does."""

    name, period_s, horizon_steps, predictor = "mpc", 0.2, 3, None
    trim_u = np.full(8, 400.0)

    def __init__(self, plans_from_tube: bool = True):
        self.calls, self.resets = [], 0
        self.plans_from_tube = plans_from_tube

    def disturbance(self):
        return None

    def observe(self, x, predicted, duration_s):
        """(No observer: nothing learnt.)"""

    def control(self, x, reference, t_s, u_prev, x_plan=None, learn=True):
        reference_horizon(reference, t_s, self.horizon_steps, self.period_s, np.zeros(26))
        self.calls.append((t_s, u_prev.copy(), x_plan))
        return ControlResult(np.full(8, 500.0), None, "solved", False, "solved", 1.0, 0.0, 0.0, 3)

    def reset(self):
        self.resets += 1


# ------------------------------------------------------------------ plan book
@pytest.mark.parametrize("command_us", [33_200_000, 33_250_000, 33_390_000])
def test_a_mission_started_while_armed_begins_at_the_next_tick(command_us):
    """Wherever between two lockstep ticks the start command comes (the latest state's time),
    the mission's reference begins at the next tick, its first in MISSION: a 2 s mission is
    ten MISSION ticks, the same flight every time (it was nine or ten)."""
    book = PlanBook(None, ACT_US, PERIOD_US, lockstep=True)
    book.start(33_200_000, Plan(33_200_000, X, np.full(8, 450.0), None))  # the hold's tick
    guard, commander = _guard(), Commander(0.2)
    commander.set_mission(MissionReference([0, 2], [[0, 0, 1]] * 2, np.zeros((2, 3))), 0.0)
    ctx = VehicleContext(np.array([0, 0, 1.0]), command_us * 1e-6, True, True, "mpc")
    execute(Arm(), commander, guard, ctx)
    start = replace(ctx, next_tick_s=book.next_tick_us() * 1e-6)
    assert execute(StartMission(), commander, guard, start).result == mav.MAV_RESULT_ACCEPTED
    assert commander.reference_start_s == 33_400_000 * 1e-6
    ticks = 0
    for k in range(1, 20):  # the ticks after the hold's, every 0.2 s, as the node runs them
        change = commander.on_tick(np.array([0, 0, 1.0]), (33_200_000 + k * PERIOD_US) * 1e-6)
        if change is not None:
            break
        ticks += commander.mode == Mode.MISSION
    assert ticks == 10 and commander.mode == Mode.HOLD


def test_a_lockstep_plan_starts_at_once_and_steps_between_ticks():
    inner = FakeInner()
    book = PlanBook(inner, ACT_US, PERIOD_US, lockstep=True)
    assert not book.between_ticks(10_000)  # no plan yet
    first = book.start(200_000, Plan(200_000, X, np.full(8, 450.0), None, X + 0.5))
    assert np.all(first == 451.0) and inner.started[0][2] is X  # lockstep: answers x itself
    assert np.all(inner.started[0][0] == X + 0.5)  # planned from the tube nominal
    assert book.between_ticks(210_000) and not book.between_ticks(400_000)
    assert np.all(book.step_command(230_000, X, np.zeros(8)) == 3.0)  # step 3 of the plan
    inner.clear()
    assert np.all(book.step_command(230_000, X, np.full(8, 7.0)) == 7.0)  # held without it
    book.start(400_000, Plan(400_000, None, np.full(8, 450.0), None))  # not finite
    assert not inner.active and book.plan_us == 400_000
    assert np.all(book.u_prev(np.full(8, 2.0), np.ones(8)) == 2.0)
    inner.mean = np.full(8, 9.0)
    assert np.all(book.u_prev(None, np.ones(8)) == 9.0)  # the inner loop's mean when it ran


def test_a_real_time_plan_waits_for_its_apply_time():
    inner = FakeInner()
    book = PlanBook(inner, ACT_US, PERIOD_US, lockstep=False)
    book.start(0, Plan(0, X, np.full(8, 450.0), None))
    assert inner.started[0][2] is None  # real time: the inner loop steps its own prediction
    assert book.start(150_000, Plan(230_000, X, np.full(8, 460.0), None)) is None
    assert book.pending is not None and book.plan_us == 0
    command = book.realtime_command(150_000, X)  # applies at 160 ms: still the first plan
    assert command is not None and command.time_usec == 160_000 and np.all(command.u == 15.0)
    command = book.realtime_command(220_000, X)  # 230 ms: the pending plan takes over
    assert book.pending is None and book.plan_us == 230_000 and np.all(command.u == 0.0)
    assert book.realtime_command(440_000, X) is None  # past the plan's period: it holds
    book.clear()
    assert book.plan_us is None and not inner.active


def test_the_state_that_starts_a_real_time_plan_is_compared_on_the_plan_it_flew():
    """Real time: the state a period before a new plan answers with the new plan's first
    command, but its error is taken against the plan in effect at its own time (the new
    one's first state is a period later)."""
    inner = FakeInner()
    book = PlanBook(inner, ACT_US, PERIOD_US, lockstep=False)
    book.start(0, Plan(0, X, np.full(8, 450.0), None))
    book.realtime_command(100_000, X)
    assert inner.refs[-1] is None  # within a plan: the plan's own state at the step
    book.start(150_000, Plan(200_000, X, np.full(8, 460.0), None))
    command = book.realtime_command(190_000, X)  # applies at 200 ms: the new plan's step 0
    assert book.plan_us == 200_000 and command.time_usec == 200_000 and np.all(command.u == 0)
    assert np.all(inner.refs[-1] == 119.0)  # the first plan's state at 190 ms (its step 19)
    book.realtime_command(200_000, X)
    assert inner.refs[-1] is None


# --------------------------------------------------------------- state intake
def test_a_state_tells_a_restarted_or_parked_simulator():
    first = arrival(None, STATE, armed=False)
    assert not first.restarted and not first.rewound and np.all(first.home_m == STATE.payload_pos)
    last = ReceivedState(replace(STATE, time_usec=5_000_000), X, 1.0)
    restart = arrival(last, STATE, armed=True)
    assert restart.restarted and restart.rewound
    assert not arrival(last, STATE, armed=False).restarted
    flying = replace(STATE, time_usec=5_200_000, sim_status=mav.TANDEM_SIM_STATUS_RUNNING)
    assert arrival(last, flying, armed=True) == arrival(None, flying, armed=True)
    assert arrival(last, flying, armed=True).home_m is None
    assert not ReceivedState(STATE, np.full(26, np.nan), 0.0).finite and last.finite


def test_the_state_clock_waits_from_the_later_of_the_state_and_the_announcement():
    lockstep = load_timing()
    realtime = lockstep.overridden("realtime", None)
    last = ReceivedState(STATE, X, 10.0)
    assert state_clock(None, lockstep, False, 0.0) == (None, lockstep.control_period_s)
    assert state_clock(last, realtime, True, 12.0) == (10.0, realtime.control_period_s)
    assert state_clock(last, lockstep, True, 12.0) == (12.0, lockstep.lockstep_state_gap_s(True))
    assert state_clock(last, lockstep, False, 9.0)[0] == 10.0


# ---------------------------------------------------------------- announcer
def test_heartbeats_go_at_their_rate_and_at_once_on_a_change():
    a = Announcer(1.0)
    assert a.due(100.0, Mode.STANDBY, False) == Due(drops=True, heartbeat=True)
    assert a.changed_s == 100.0
    assert a.due(100.5, Mode.STANDBY, False) == Due(drops=False, heartbeat=False)
    assert a.due(100.6, Mode.HOLD, True).heartbeat and a.changed_s == 100.6  # armed: at once
    assert not a.due(101.5, Mode.HOLD, True).heartbeat
    assert a.due(101.6, Mode.HOLD, True).heartbeat and a.changed_s == 100.6
    assert DROPS_PERIOD_S > 0.2 and not a.due(101.8, Mode.HOLD, True).drops
    a.request()  # a ground station's status: both at once
    assert a.due(101.9, Mode.HOLD, True) == Due(drops=True, heartbeat=True)


# -------------------------------------------------------------- fc messages
def test_the_outbound_frames_carry_the_values_they_are_given():
    msg = actuator_controls(1_000, np.full(8, 500.0), 1000.0, armed=True, lockstep=True)
    assert msg.controls[:8] == [0.5] * 8 and msg.controls[8:] == [0.0] * 8
    assert msg.mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and msg.flags == 1
    assert not actuator_controls(0, np.zeros(8), 1.0, False, False).flags
    assert heartbeat(Mode.HOLD, True, True).system_status == mav.MAV_STATE_CRITICAL
    assert heartbeat(Mode.HOLD, True, False).system_status == mav.MAV_STATE_ACTIVE
    beat = heartbeat(Mode.STANDBY, False, True)
    assert beat.system_status == mav.MAV_STATE_STANDBY and beat.custom_mode == Mode.STANDBY
    park = park_request()
    assert (park.target_system, park.target_component) == tuple(keys.SIMULATOR)
    assert park.command == mav.MAV_CMD_TANDEM_RESET
    report = TickReport(7, 3, "lqr", Mode.HOLD, None, 4, -0.1, 2, 0.05, np.array([1.0, 2, 3]))
    status = controller_status(report)
    assert (status.time_usec, status.tick, status.failsafe, status.missed_deadlines) == (7, 3, 4, 2)
    assert status.qp_status == mav.TANDEM_QP_STATUS_NOT_RUN and status.horizon_len == 0
    assert status.ref_pos == [1.0, 2.0, 3.0] and status.cost != status.cost  # NaN: no law


# ------------------------------------------------------------------- fence
def test_the_fence_each_tick_says_a_breach_once_and_acts_on_it():
    guard, commander = _guard(), Commander(0.2)
    guard.replace((SQUARE, HOLE), [], [0, 0, 0], False)
    commander.arm([0.4, 0, 1], 0.0)
    assert watch(guard, commander, [0, 0, 0], [0.4, 0, 1], 0.2).changed is False
    out = watch(guard, commander, [0, 0, 0], [0.6, 0, 1], 0.4)
    assert out.changed and out.text.severity == mav.MAV_SEVERITY_CRITICAL and not out.motors_off
    assert out.text.text.startswith("fc: geofence breach: hold")
    again = watch(guard, commander, [0, 0, 0], [0.7, 0, 1], 0.6)
    assert not again.changed and again.text is None  # still outside: said once
    assert watch(guard, commander, [0, 0, 0], [0.4, 0, 1], 0.8).changed  # back inside
    guard.action = 4  # terminate
    assert watch(guard, commander, [0, 0, 0], [0.6, 0, 1], 1.0).motors_off
    assert not commander.armed


def test_a_fence_upload_is_stored_or_refused_with_its_reason():
    guard = _guard()
    text = upload(guard, encode_zones((SQUARE, HOLE), 1, 1), [0, 0, 0], False)
    assert text == info("fc: geofence 2 zone(s) with the box") and guard.fence.active
    with pytest.raises(ValueError, match="does not allow the payload"):
        upload(guard, encode_zones((SQUARE, HOLE), 1, 1), [1.0, 0.0, 1.0], True)
    assert upload(guard, [], [0, 0, 0], True).text == "fc: geofence cleared: the box only"
    through = MissionReference([0, 5], [[0, 0, 1], [1.8, 0, 1]], [[0, 0, 0], [0, 0, 0]])
    assert mission_refusal(through, None, guard) == ""  # cleared: nothing refused
    guard.replace((SQUARE, HOLE), [], [0, 0, 0], False)
    assert mission_refusal(through, None, guard).startswith("leaves the uploaded geofence")


# --------------------------------------------------------------- reference
@pytest.mark.parametrize(
    "ref",
    [
        MissionReference([0, 2, 5], [[0, 0, 1], [0.5, 0.2, 1.1], [1, 0, 1]], np.zeros((3, 3))),
        GotoReference([0, 0, 1], [1, 0.5, 1.2], 0.2),
        HoldReference([0.1, 0.2, 1.0]),
    ],
)
def test_the_reference_is_sampled_once_per_instant_and_bit_for_bit(ref):
    calls = []

    def source(t):
        calls.append(np.size(t))
        return Shifted(ref, 1.0)(t)

    source.takes_arrays = True  # type: ignore[attr-defined]
    sampled = SampledReference(source)
    reference_horizon(sampled, 2.2, 10, 0.2, np.zeros(26))
    assert calls == [11]
    assert sampled.position(2.2).tobytes() == Shifted(ref, 1.0)(2.2)[0].tobytes()
    assert calls == [11]  # the tick's instant was in the horizon: no second call
    assert sampled.position(2.3).tobytes() == Shifted(ref, 1.0)(2.3)[0].tobytes()
    assert calls == [11, 1]  # a new instant: sampled once


# ------------------------------------------------------------------- pilot
def _pilot():
    law = FakeLaw()
    schedule = CommandSchedule(0.2, 0.05, lambda x, u, duration_s: x)
    return Pilot({"mpc": law}, "mpc", schedule, PlanBook(None, ACT_US, PERIOD_US, True)), law


def test_the_pilot_commands_when_armed_and_keeps_the_last_on_a_non_finite_state():
    pilot, law = _pilot()
    hold = Shifted(HoldReference([0.1, 0.2, 1.0]), 0.0)
    payload = np.array([0.0, 0.0, 1.0])
    off = pilot.solve(X, 0, 0, False, hold, payload)
    assert off.command is None and off.result is None and off.ref_pos_m is payload
    on = pilot.solve(X, 200_000, 200_000, True, hold, payload)
    assert on.command.time_usec == 200_000 and np.all(on.command.u == 500.0)
    assert np.all(on.ref_pos_m == [0.1, 0.2, 1.0]) and law.calls[0][0] == 200_000 * 1e-6
    assert np.all(law.calls[0][1] == law.trim_u)  # u_prev: trim before the first command
    assert pilot.schedule.sent and np.all(pilot.u_applied == 500.0)
    nan = pilot.solve(np.full(26, np.nan), 400_000, 400_000, True, hold, payload)
    assert nan.result is None and np.all(nan.command.u == 500.0)  # the last command held
    assert len(law.calls) == 1  # a non-finite state never reaches the law
    step = pilot.step(ReceivedState(STATE, X, 0.0), armed=True)
    assert step is not None and np.all(step.u == 500.0)  # no inner loop: the tick's held
    assert pilot.step(ReceivedState(STATE, X, 0.0), armed=False) is None
    assert pilot.last_safe().time_usec == 400_000
    pilot.forget()
    assert pilot.u_applied is None and law.resets == 1 and pilot.last_safe() is None


@pytest.mark.parametrize("plans_from_tube", [True, False])
def test_the_inner_loop_starts_from_the_state_the_law_planned_from(plans_from_tube):
    """The MPC plans from the tube nominal and the inner loop tracks its plan from there; a
    law acting on the measured state (the LQR) gets no tube state, and the inner loop's
    nominal starts from the measurement (the review's item 6: it started from a tube state
    the LQR's input was never computed for)."""
    law, inner = FakeLaw(plans_from_tube), FakeInner()
    schedule = CommandSchedule(0.2, 0.05, lambda x, u, duration_s: x)
    pilot = Pilot({"mpc": law}, "mpc", schedule, PlanBook(inner, ACT_US, PERIOD_US, True))
    hold = Shifted(HoldReference([0.1, 0.2, 1.0]), 0.0)
    pilot.solve(X, 200_000, 200_000, True, hold, np.array([0.0, 0.0, 1.0]))
    x_plan = law.calls[0][2]
    [(x_tick, _, x_answered)] = inner.started
    assert x_answered is X  # lockstep: the tick's first step answers the measurement
    if plans_from_tube:
        assert np.all(x_plan == X + 0.5) and np.all(x_tick == X + 0.5)
    else:
        assert x_plan is None and x_tick is X


def test_in_real_time_the_observer_learns_each_measured_state_not_the_predicted_one():
    """Real time, the offset-free MPC: a tick solves for the state predicted at its
    command's time, but its observer folds in the measured state, at its own time, against
    the prediction from the last tick's measured state over the commands the sim held (the
    inner loop's too); the solve does not learn again. Learning from the predicted state fed
    the estimate back into its own measurement: in ``up --realtime`` on sensors the spiral
    tracked 8.0 mm against 2.5 mm on the truth (2.5 mm now)."""
    vehicle = load_vehicle()
    dm = discrete_model(vehicle, 0.2)
    law = build_laws(dm, load_controller_config(), vehicle)["mpc"]
    schedule = CommandSchedule(0.2, 0.08, lambda x, u, duration_s: pytest.fail("nominal"))
    pilot = Pilot({"mpc": law}, "mpc", schedule, PlanBook(None, ACT_US, PERIOD_US, False))
    hold = Shifted(HoldReference([0.0, 0.0, 1.0]), 0.0)
    rng = np.random.default_rng(5)

    def tick(state_us, apply_us, x):
        got = ReceivedState(replace(STATE, time_usec=state_us), x, 0.0)
        solved = pilot.solve(pilot.begin_tick(got, apply_us), state_us, apply_us, True, hold,
                             x[[0, 2, 4]])  # fmt: skip
        pilot.sent(solved.command)

    observer = law.mpc.observer
    tick(0, 0, dm.trim.x)  # the first command: nothing to predict, learnt as in lockstep
    x1 = dm.trim.x + rng.normal(0.0, 1e-3, 26)
    tick(110_000, 200_000, x1)
    pilot.sent(Command(120_000, dm.trim.u + 5.0))  # an inner-loop command the sim holds
    assert not np.any(observer.estimate)  # no measured pair yet
    x2 = dm.trim.x + rng.normal(0.0, 1e-3, 26)
    twin = copy.deepcopy(observer)
    predicted = schedule.predict_to(x1, 110_000, 305_000, law.predictor)
    twin.observe(x2, predicted, 0.195)
    tick(305_000, 400_000, x2)
    assert np.any(observer.estimate) and np.array_equal(observer.estimate, twin.estimate)
    pilot.forget()
    assert pilot.measured is None and not schedule.held


# ------------------------------------------------------- setpoints, commands
def _setpoint(x, y, z, frame=mav.MAV_FRAME_LOCAL_NED, mask=0, target=(1, 1)):
    return mav.MAVLink_set_position_target_local_ned_message(
        0, *target, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0
    )


def test_a_go_to_setpoint_is_checked_then_flown_once():
    guard, commander = _guard(), Commander(0.2)
    commander.arm([0, 0, 1], 0.0)
    here = np.array([0.0, 0.0, 1.0])
    assert fly_to(_setpoint(1, 0, -1, target=(2, 1)), 1, 1, commander, guard, here, 0.0) is None
    bad = fly_to(_setpoint(1, 0, -1, mask=0b111), 1, 1, commander, guard, here, 0.0)
    assert bad == refusal("fc: only absolute MAV_FRAME_LOCAL_NED position setpoints are supported")
    assert (
        "refused: outside the geofence"
        in fly_to(_setpoint(0, 0, -30), 1, 1, commander, guard, here, 0.0).text
    )
    assert fly_to(_setpoint(0, -1, -1), 1, 1, commander, guard, here, 0.0) == info(
        "fc: GOTO [0.0, 1.0, 1.0]"
    )
    assert commander.mode == Mode.GOTO
    assert fly_to(_setpoint(0, -1, -1), 1, 1, commander, guard, here, 0.0) is None  # the same


def test_commands_answer_status_requests_and_fence_parameters():
    request = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0
    )
    assert decode_command(request, 1, 1, {"mpc"}) == RequestStatus()
    guard, commander = _guard(), Commander(0.2)
    ctx = VehicleContext(np.zeros(3), 0.0, True, False, "mpc")
    assert execute(RequestStatus(), commander, guard, ctx).result == mav.MAV_RESULT_ACCEPTED
    denied = execute(SetGeofence(9, 0, 0), commander, guard, ctx)
    assert denied.result == mav.MAV_RESULT_DENIED and denied.text.startswith("GF_ACTION 9")
    assert execute(SetGeofence(1, 3.0, 0), commander, guard, ctx).result == mav.MAV_RESULT_ACCEPTED
    assert guard.action == 1
    assert execute(Arm(), commander, guard, ctx).mode_text == "HOLD (armed)"
    assert execute(Arm(), commander, guard, ctx).mode_text == ""  # armed already: no change


# --------------------------------------------------------- failsafes, texts
def test_link_failsafes_say_what_they_did():
    commander = Commander(0.2)
    commander.set_mission(MissionReference([0, 5], [[0, 0, 1]] * 2, np.zeros((2, 3))), 0.0)
    commander.start_mission(0.0)  # selected disarmed: starts on arming
    commander.arm([0, 0, 1], 0.0)
    assert commander.mode == Mode.MISSION
    texts = link_alarms([STATE_LOST, GCS_LOST], 0.84, True, commander, np.zeros(3), 1.0)
    assert [t.text for t in texts] == [
        "fc: no state for 0.8s: keeping last command",
        "fc: GCS heartbeat lost: HOLD",
    ]
    assert commander.mode == Mode.HOLD
    assert link_alarms([GCS_LOST], 0, False, commander, np.zeros(3), 1.0)[0].text.endswith(
        "continuing"
    )
    f, text = state_age_check(Failsafes(), 0.5, 0.4, True, commander, np.zeros(3), 1.0)
    assert f.has(STATE_LATE) and text.text == "fc: state 0.50 s old (limit 0.40 s): mode kept"
    assert state_age_check(f, 0.6, 0.4, True, commander, np.zeros(3), 1.0) == (f, None)
    f, text = state_age_check(f, 0.1, 0.4, True, commander, np.zeros(3), 1.0)
    assert not f and text.text == "fc: states on time again"


def test_refusals_are_said_at_most_once_per_interval_each():
    speaker = Speaker(2.0)
    assert speaker.frames(refusal("fc: no"), 0.0)
    assert speaker.frames(refusal("fc: no"), 1.0) is None
    assert speaker.frames(refusal("fc: other"), 1.0)
    assert speaker.frames(info("fc: yes"), 1.0) and speaker.frames(info("fc: yes"), 1.0)
    assert speaker.frames(refusal("fc: no"), 2.0)


def test_the_pilot_answers_each_lockstep_state_once():
    pilot, _ = _pilot()
    running, paused = mav.TANDEM_SIM_STATUS_RUNNING, mav.TANDEM_SIM_STATUS_PAUSED
    hold = Shifted(HoldReference([0.1, 0.2, 1.0]), 0.0)
    assert pilot.answer(0, running, armed=True) == "tick"
    x = pilot.begin_tick(ReceivedState(STATE, X, 0.0), 0)
    assert x is X and pilot.last_tick_us == 0  # lockstep: the state itself
    assert pilot.answer(0, running, armed=False) is None  # ticked, disarmed: nothing
    pilot.sent(pilot.solve(x, 0, 0, True, hold, np.zeros(3)).command)
    assert pilot.answer(0, running, armed=True) is None  # answered once
    assert pilot.answer(0, paused, armed=True) == "resend"  # the paused sim lost it
    assert pilot.answer(ACT_US, running, armed=True) == "step"  # inside the tick's period
    assert pilot.answer(PERIOD_US, running, armed=True) == "tick"
    pilot.forget_answers()
    assert pilot.answer(0, running, armed=True) == "tick"


# ------------------------------------------------------- vehicle view, links
def test_the_vehicle_view_answers_what_commands_depend_on():
    view = VehicleView()
    ctx = view.context("lqr")
    assert not ctx.live_state and not ctx.airborne and ctx.controller == "lqr"
    assert np.all(view.payload_m() == 0.0) and view.sim_time_s() == 0.0
    view.last_state = ReceivedState(STATE, X, 0.0)
    view.sim_status = mav.TANDEM_SIM_STATUS_RUNNING
    assert view.context("mpc").live_state and view.airborne() and not view.motors_cut()
    view.motors_off_output = True
    assert view.motors_cut()
    view.sim_status = mav.TANDEM_SIM_STATUS_DIVERGED
    assert not view.context("mpc").live_state and not view.motors_cut()
    assert view.set_failsafe(STATE_LOST, True) and not view.set_failsafe(STATE_LOST, True)
    assert view.failsafes.has(STATE_LOST)


def test_the_links_raise_state_lost_after_the_state_clock_and_gcs_lost_once_heard():
    from flight.node_config import load_node_config

    timing, cfg = load_timing().overridden("realtime", None), load_node_config()
    commander, view = Commander(0.2), VehicleView()
    commander.arm([0, 0, 1], 0.0)
    assert watch_links(view, 100.0, commander, timing, cfg, 0.0) == []  # no state yet
    view.last_state = ReceivedState(STATE, X, 100.0)
    lost_after = cfg.state_timeout_ticks * timing.control_period_s
    assert watch_links(view, 100.0 + lost_after / 2, commander, timing, cfg, 0.0) == []
    [text] = watch_links(view, 100.0 + 2 * lost_after, commander, timing, cfg, 0.0)
    assert "no state for" in text.text and view.failsafes.has(STATE_LOST)
    view.gcs_rx_s = 100.0
    later = 100.0 + cfg.gcs_heartbeat_timeout_s + 1.0
    [text] = watch_links(view, later, commander, timing, cfg, 0.0)
    assert text.text.startswith("fc: GCS heartbeat lost") and view.failsafes.has(GCS_LOST)
    assert watch_links(view, later + 1.0, commander, timing, cfg, 0.0) == []  # said once
