"""tandem-fc's process shell: a loop that turns bus messages into calls on pure parts and
their answers into frames (flight/README.md has what it consumes and publishes).

The decisions are the pure parts': :mod:`flight.state_intake` (what a state means),
:mod:`flight.pilot` (what a state gets, the laws' tick, the reference sampled once per
instant), :mod:`flight.plan_book` (which plan and inner-loop step answers it),
:mod:`flight.rt_schedule` (the real-time command grid), :mod:`flight.transitions` (a tick's
mode and fence transitions), :mod:`flight.commands` and :mod:`flight.setpoint` (COMMAND_LONG,
go-tos), :mod:`flight.mission_server` (uploads), :mod:`flight.fence_guard`,
:mod:`flight.failsafes`, :mod:`flight.announcer` (periodic frames); they answer with frames
(:mod:`flight.fc_messages`) and texts (:mod:`flight.effects`). The shell holds the
transport, the wall clock and the order of events: bus callbacks only enqueue and one thread
runs the loop, so ticks and commands are handled in a deterministic order. The simulator's
frames are addressed to the fc and, in lockstep, read by the loop's thread itself
(:class:`messages.inbox.NodeInbox`); its rotor commands go to the simulator addressed, their
public copies once per tick (:mod:`messages.copies`). Actuator commands
go out only while armed (or as motors-off after a forced disarm in flight), so a restarted
controller never overrides a vehicle it has not armed.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time

import numpy as np

from common.reach import Fence, ReachLimits
from common.realtime import request_realtime
from common.timing import TimingConfig
from common.vehicle import VehicleParams
from flight.announcer import Announcer
from flight.commander import Commander
from flight.commands import LoadCase, RequestStatus, decode_command, execute
from flight.effects import Speaker, Text, critical, info, notice, refusal, warning
from flight.estimator import state_of
from flight.failsafes import (
    ESTIMATOR,
    GCS_LOST,
    STATE_LOST,
    Failsafes,
    state_age_check,
)
from flight.fc_messages import (
    TickReport,
    actuator_controls,
    controller_status,
    heartbeat,
)
from flight.fence_guard import FenceGuard, mission_refusal, upload
from flight.link_watch import watch_links
from flight.mission_server import MissionServer
from flight.navigation import SensorFeed
from flight.node_config import FlightNodeConfig
from flight.pilot import Pilot
from flight.rt_schedule import Command, advance_timer
from flight.setpoint import fly_to
from flight.state_intake import ReceivedState, arrival
from flight.transitions import tick_transitions
from flight.vehicle_view import VehicleView
from messages import keys
from messages.bus import Bus
from messages.copies import TelemetryCopies
from messages.dialect import mavlink as mav
from messages.drops import drops_messages
from messages.inbox import NodeInbox
from messages.sensors import SENSOR_MESSAGES
from messages.state import decode_sim_state

LOG = logging.getLogger("tandem.fc")

MISSION_MESSAGES = (  # the mission and fence protocol (flight.mission_server)
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_CLEAR_ALL",
)
# besides the state feed: TANDEM_SIM_STATE, or the sensors (flight.navigation)
INBOUND = [
    "COMMAND_LONG",
    "COMMAND_INT",
    *MISSION_MESSAGES,
    "SET_POSITION_TARGET_LOCAL_NED",
    "HEARTBEAT",
]
REFUSAL_TEXT_INTERVAL_S = 2.0  # s: one WARNING STATUSTEXT per refusal text at most this often


class FlightNode:
    """The flight controller process on ``bus``; ``run()`` blocks until ``stop()``.

    Its parts (flight.run.build_flight_node builds them): ``pilot`` (the laws, the command
    schedule, the plans under the inner loop), ``fence`` (the uploaded geofence with its
    box), ``reach`` (the limits and box missions are checked against; None: unchecked),
    ``sensors`` (the estimator fed by the simulator's sensor models; None: the fc flies on
    TANDEM_SIM_STATE, the truth, and with it never subscribes to the truth).
    """

    def __init__(
        self,
        pilot: Pilot,
        vehicle: VehicleParams,
        timing: TimingConfig,
        node_cfg: FlightNodeConfig,
        bus: Bus,
        fence: FenceGuard,
        reach: tuple[ReachLimits, Fence] | None = None,
        sensors: SensorFeed | None = None,
    ):
        self.pilot = pilot
        self.vehicle = vehicle
        self.timing = timing
        self.lockstep = timing.mode == "lockstep"
        self.cfg = node_cfg
        self.bus = bus
        self._rephase_at: float | None = None  # real time: wall time of a re-anchored tick
        self.me = keys.FLIGHT_CONTROLLER
        self.commander = Commander(node_cfg.goto_speed_m_s)
        self.fence = fence
        self.reach = reach
        self.missions = MissionServer(
            self.me.sysid,
            self.me.compid,
            self._mission_accepted,
            node_cfg.mission_item_timeout_s,
            node_cfg.mission_max_retries,
            on_fence=self._fence_uploaded,
        )
        self.sensors = sensors
        self.stale_inner_states = 0  # real time: states too old for an inner-loop command
        self.tick = 0
        self.missed_deadlines = 0
        self.view = VehicleView()
        self.announcer = Announcer(1.0 / node_cfg.heartbeat_rate_hz)
        state_feed = ["TANDEM_SIM_STATE"] if sensors is None else list(SENSOR_MESSAGES)
        self._inbox = NodeInbox.addressed(  # the simulator's frames; the callbacks' items
            bus, state_feed, keys.SIMULATOR, self.lockstep, lambda msg: (msg, time.monotonic())
        )
        self.rejected_messages = 0  # inbound messages a handler failed on (logged)
        self._stop = threading.Event()
        self.speaker = Speaker(REFUSAL_TEXT_INTERVAL_S)
        self.load_case_from: tuple[int, int] | None = None  # LOAD_CASE's sender: rebuild me
        self._subscriptions = [bus.subscribe([name], self._enqueue) for name in INBOUND]
        self._copies = TelemetryCopies(bus, keys.SIMULATOR)  # rotor commands: copies per tick

    # ------------------------------------------------------------------ plumbing
    def _enqueue(self, msg, key) -> None:
        self._inbox.put((msg, time.monotonic()))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop taking messages from the bus (a node replaced by its next case's)."""
        for sub in self._subscriptions:
            sub.close()
        self._inbox.close()
        self._copies.flush()

    def answer_load_case(self, sender: tuple[int, int], error: str | None = None) -> None:
        """COMMAND_ACK of a LOAD_CASE from ``sender``: ACCEPTED by the node built for the case,
        or FAILED with ``error`` (then this node, the previous case's, is reset and flies on)."""
        result = mav.MAV_RESULT_ACCEPTED if error is None else mav.MAV_RESULT_FAILED
        if error is not None:
            self.commander.reset()
            self._fresh_start()
            self.load_case_from = None
            self._stop.clear()
            self._say(Text(mav.MAV_SEVERITY_ERROR, f"fc: case not loaded: {error}"))
        self.bus.publish(
            mav.MAVLink_command_ack_message(
                mav.MAV_CMD_TANDEM_LOAD_CASE, result, 0, 0, sender[0], sender[1]
            )
        )

    def _say(self, text: Text) -> None:
        """Log and publish ``text`` (a refusal said too lately: neither)."""
        frames = self.speaker.frames(text, time.monotonic())
        if frames is None:
            return
        (LOG.warning if text.severity <= mav.MAV_SEVERITY_WARNING else LOG.info)(text.text)
        for msg in frames:
            self.bus.publish(msg)

    # ---------------------------------------------------------------- main loop
    def run(self) -> None:
        realtime = not self.lockstep
        if realtime:
            self._say(info(f"fc: {request_realtime()}"))
        period = self.timing.control_period_s
        next_tick = time.monotonic() + period
        self._housekeeping(time.monotonic())  # the first heartbeat now, not after a wait
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, next_tick - now) if realtime else 0.05
            try:
                msg, t_rx = self._inbox.get(timeout=min(timeout, 0.05))
                self._dispatch(msg, t_rx)
            except queue.Empty:
                self._copies.flush()
            now = time.monotonic()
            if realtime and now >= next_tick:
                self._realtime_tick()
                next_tick, skipped = advance_timer(
                    next_tick, time.monotonic(), period, self._rephase_at
                )
                self._rephase_at = None
                self.missed_deadlines += skipped
            self._housekeeping(now)
        self._copies.flush()

    def handle_pending(self) -> int:
        """Handle every message queued now, in arrival order: the loop's work without its clock
        (the shell's unit tests drive the node with it, on an in-memory bus); the count."""
        n = 0
        while True:
            try:
                msg, t_rx = self._inbox.get_nowait()
            except queue.Empty:
                return n
            self._dispatch(msg, t_rx)
            n += 1

    def _dispatch(self, msg, t_rx: float) -> None:
        """Handle one inbound message; a message that makes a handler fail is logged and
        counted, never allowed to end the process."""
        try:
            self._handle(msg, t_rx)
        except Exception:
            self.rejected_messages += 1
            LOG.exception("fc: %s rejected", msg.get_type())

    def _handle(self, msg, t_rx: float) -> None:
        name = msg.get_type()
        if name == "TANDEM_SIM_STATE":
            s = decode_sim_state(msg)
            self._on_state(ReceivedState(s, state_of(s), t_rx))
        elif name == "TANDEM_SENSOR_TICK" and self.sensors is not None:
            self.sensors.on_tick(msg, t_rx)
            self._sensor_states_due(time.monotonic())
        elif name in SENSOR_MESSAGES and self.sensors is not None:
            self.sensors.on_sensor(msg)
            self._sensor_states_due(time.monotonic())
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif name in MISSION_MESSAGES:
            self._publish_all(self.missions.handle(msg, time.monotonic()))
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg)
        elif name == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS:
            self.view.gcs_rx_s = t_rx
            if self.view.set_failsafe(GCS_LOST, False):
                self._say(notice("fc: GCS link back"))

    def _publish_all(self, msgs: list) -> None:
        """Publish ``msgs`` in order, each run of one message name as one batch (a block of
        mission requests: one put)."""
        for _, run in itertools.groupby(msgs, key=lambda m: m.get_type()):
            self.bus.publish_batch(list(run))

    def _housekeeping(self, now: float) -> None:
        if self.sensors is not None:
            self._sensor_states_due(now)  # a tick whose IMU frame was lost goes on without it
        replies = self.missions.poll(now)
        self._publish_all(replies)
        if any(reply.get_type() == "MISSION_ACK" for reply in replies):
            self._say(warning("fc: mission upload timed out"))
        due = self.announcer.due(now, self.commander.mode, self.commander.armed)
        if due.drops:
            for msg in drops_messages(self.bus.drops):
                self.bus.publish(msg)
        if due.heartbeat:
            self.bus.publish(
                heartbeat(int(self.commander.mode), self.commander.armed, bool(self.view.failsafes))
            )
            self.bus.publish(self.fence.status())
        changed_s = self.announcer.changed_s
        for text in watch_links(self.view, now, self.commander, self.timing, self.cfg, changed_s):
            self._say(text)

    # ------------------------------------------------------------------- states
    def _on_state(self, got: ReceivedState) -> None:
        """A vehicle state (the truth or the estimate): answer it (lockstep) or feed the inner
        loop (real time)."""
        s = got.sim
        self.view.sim_status = s.sim_status
        if self.view.set_failsafe(STATE_LOST, False):
            self._say(notice("fc: state back"))
        seen = arrival(self.view.last_state, s, self.commander.armed)
        if seen.restarted:
            self.commander.disarm(force=True, airborne=False)
            self.pilot.forget()
            self._say(critical("fc: the simulator restarted: disarmed"))
        if seen.home_m is not None:
            self.view.home_m = seen.home_m
            self.fence.set_home(seen.home_m)
        if seen.rewound:  # the sim parked: answer afresh
            self.pilot.forget_answers()
            self.pilot.forget()
        last_us = None if self.view.last_state is None else self.view.last_state.time_usec
        self.pilot.schedule.observe_state(got.time_usec, last_us)
        self.view.last_state = got
        if not self.lockstep:
            self._realtime_actuator_step(got)
            return
        answer = self.pilot.answer(got.time_usec, s.sim_status, self.commander.armed)
        if answer == "step":
            self._actuator_step(got)
        elif answer == "tick":
            self._control_tick(got, got.t_rx_s + self.timing.control_period_s)
        elif answer == "resend" and self.pilot.last_sent is not None:
            self._send(self.pilot.last_sent)

    def _actuator_step(self, got: ReceivedState) -> None:
        """Lockstep, between two controller ticks: the inner loop's rotor speeds for this state
        (without an inner loop, the tick's held), or motors off after a forced disarm."""
        command = self.pilot.step(got, self.commander.armed)
        if command is not None:
            self._send(command)
        elif self.view.motors_cut():
            self._send(Command(got.time_usec, np.zeros(8)))

    def _realtime_actuator_step(self, got: ReceivedState) -> None:
        """Real time: the inner loop's rotor speeds for a state, one actuator period after it
        (flight.plan_book); none for a state that waited in the inbox more than two actuator
        periods (a starved fc working off a backlog: corrections for old states, applied late
        and in a burst, would push the wrong way; the last command holds, and they are
        counted in ``stale_inner_states``)."""
        plans = self.pilot.plans
        if plans.inner is None or not self.commander.armed or self.view.failsafes.has(STATE_LOST):
            return
        if time.monotonic() - got.t_rx_s > 2.0 * self.timing.actuator_period_s:
            self.stale_inner_states += 1
            self._say(
                refusal("fc: inner loop: states arrive late (starved fc), corrections skipped")
            )
            return
        command = plans.realtime_command(got.time_usec, got.x)
        if command is not None:
            self._send(command)

    def _fresh_start(self) -> None:
        """A reset: no failsafe, no command, no state answered."""
        self.view.failsafes = Failsafes()
        self.pilot.forget()
        self.pilot.forget_answers()

    # ------------------------------------------------------------------- ticks
    def _realtime_tick(self) -> None:
        got = self.view.last_state
        if got is None:
            return
        if self.view.failsafes.has(STATE_LOST):
            last = self.pilot.last_safe()
            if last is not None and self.commander.armed:
                self._send(last)
            return
        waiting = self.view.sim_status == mav.TANDEM_SIM_STATUS_WAITING
        slot = self.pilot.schedule.plan(got.time_usec, got.t_rx_s, waiting, self.commander.armed)
        self.missed_deadlines += slot.missed
        self._control_tick(got, slot.deadline_s, slot.apply_us)
        if slot.rephase_at_s is not None:
            self._rephase_at = slot.rephase_at_s
        self._check_state_age(time.monotonic() - got.t_rx_s)

    def _check_state_age(self, age_s: float) -> None:
        """Real time: the DEADLINE failsafe of a command answering a state ``age_s`` old."""
        flying = self.commander.armed and self.view.sim_status == mav.TANDEM_SIM_STATUS_RUNNING
        limit_s, payload, t_s = self.cfg.realtime_max_state_age_s, *self.view.where()
        self.view.failsafes, text = state_age_check(
            self.view.failsafes, age_s, limit_s, flying, self.commander, payload, t_s
        )
        if text is not None:
            self._say(text)

    def _control_tick(self, got: ReceivedState, deadline: float, apply_us: int | None = None):
        """One control tick on the state ``got``. The command takes effect at ``apply_us``
        (default: the state's time, as in lockstep); for a later time the controller solves
        for the state predicted there (real time)."""
        state_us = got.time_usec
        apply_us = state_us if apply_us is None else apply_us
        t_s = apply_us * 1e-6
        x = self.pilot.begin_tick(got, apply_us)
        payload = got.sim.payload_pos
        moved = tick_transitions(self.commander, self.fence, self.view.home_m, payload, t_s)
        self.view.motors_off_output |= moved.motors_off
        for effect in moved.effects:  # texts and frames, in order
            if isinstance(effect, Text):
                self._say(effect)
            else:
                self.bus.publish(effect)
        finite = bool(np.all(np.isfinite(x)))
        if self.view.set_failsafe(ESTIMATOR, not finite) and not finite:
            self._say(critical("fc: non-finite state: last command"))
        reference = self.commander.reference_sample(t_s)
        solved = self.pilot.solve(x, state_us, apply_us, self.commander.armed, reference, payload)
        if solved.command is not None:
            self._send(solved.command)
        elif self.view.motors_cut():
            self._send(Command(apply_us, np.zeros(8)))
        published = time.monotonic()
        slack = deadline - published
        if slack < 0 and self.commander.armed:
            self.missed_deadlines += 1
        report = TickReport(
            state_us=state_us,
            tick=self.tick,
            controller=self.pilot.controller,
            mode=int(self.commander.mode),
            result=solved.result,
            failsafe_bits=self.view.failsafes.bits,
            deadline_slack_s=slack,
            missed_deadlines=self.missed_deadlines,
            latency_s=published - got.t_rx_s,
            ref_pos_m=solved.ref_pos_m,
        )
        self.bus.publish(controller_status(report))
        self._copies.flush()
        self.tick += 1

    # ---------------------------------------------------------------- outbound
    def _sensor_states_due(self, now: float) -> None:
        """Flying on sensors: the vehicle state of every tick whose samples are in (or that
        waited long enough), as a state from the simulator would be."""
        assert self.sensors is not None
        for got in self.sensors.ready(now):
            self._on_state(got)
            self._publish_estimate()

    def _publish_estimate(self) -> None:
        """TANDEM_ESTIMATE when due, and a text when the motion capture is lost or back."""
        assert self.sensors is not None
        for msg in self.sensors.estimate_messages():
            self.bus.publish(msg)
        text = self.sensors.mocap_change()
        if text is not None:
            lost = "no motion capture" in text
            self._say(warning(text) if lost else notice(text))

    def _send(self, command: Command) -> None:
        """HIL_ACTUATOR_CONTROLS of ``command`` (and the estimator told, flying on sensors)."""
        self.pilot.sent(command)
        if self.sensors is not None:
            self.sensors.command(command.time_usec, command.u)
        armed, u_max = self.commander.armed, self.vehicle.rotor_speed_max
        msg = actuator_controls(command.time_usec, command.u, u_max, armed, self.lockstep)
        self._copies.send([msg])

    # ---------------------------------------------------------------- commands
    def _fence_uploaded(self, items) -> None:
        """A complete geofence upload (empty: cleared): stored, or refused with the reason
        (raises ValueError: MAV_MISSION_DENIED)."""
        airborne = self.commander.armed and self.view.airborne()
        try:
            text = upload(self.fence, items, self.view.payload_m(), airborne)
        except ValueError as exc:
            self._say(refusal(f"fc: geofence refused: {exc}"))
            raise
        self._say(text)

    def _mission_accepted(self, mission) -> None:
        """A complete upload: checked against the geofence and the speed the vehicle tracks
        (common.reach; raises ValueError, and the mission is DENIED)."""
        error = mission_refusal(mission, self.reach, self.fence)
        if error:
            self._say(refusal(f"fc: mission refused: {error}"))
            raise ValueError(error)
        self.commander.set_mission(mission, self.view.sim_time_s())
        self._say(
            info(
                f"fc: mission accepted: {len(mission.times_s)} waypoints, {mission.duration_s:.1f}s",
            )
        )

    def _ack(self, cmd, result: int, text: str = "") -> None:
        self.bus.publish(
            mav.MAVLink_command_ack_message(
                cmd.command, result, 0, 0, cmd.get_srcSystem(), cmd.get_srcComponent()
            )
        )
        if text:
            accepted = result == mav.MAV_RESULT_ACCEPTED
            self._say(info(f"fc: {text}") if accepted else refusal(f"fc: {text}"))

    def _on_command(self, cmd) -> None:
        request = decode_command(cmd, self.me.sysid, self.me.compid, self.pilot.laws)
        if request is None:
            return
        if isinstance(request, RequestStatus):  # a ground station's status: at once
            self.announcer.request()
        if isinstance(request, LoadCase):  # run() returns; the shell builds the case's node
            self.load_case_from = (cmd.get_srcSystem(), cmd.get_srcComponent())
            self._stop.set()
            return
        next_us = self.pilot.plans.next_tick_us() if self.lockstep else None
        context = self.view.context(
            self.pilot.controller, None if next_us is None else next_us * 1e-6
        )
        outcome = execute(request, self.commander, self.fence, context)
        if outcome.controller is not None:
            self.pilot.controller = outcome.controller
        if outcome.motors_off_output is not None:
            self.view.motors_off_output = outcome.motors_off_output
        if outcome.reset:
            self._fresh_start()
        self._ack(cmd, outcome.result, outcome.text)
        if outcome.mode_text:
            self._say(info(f"fc: {outcome.mode_text}"))

    def _on_position_target(self, msg) -> None:
        payload, t_s = self.view.payload_m(), self.view.sim_time_s()
        me, commander = self.me, self.commander
        text = fly_to(msg, me.sysid, me.compid, commander, self.fence, payload, t_s)
        if text is not None:
            self._say(text)
