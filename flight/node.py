"""tandem-fc process shell: ticks the controller at 5 Hz, the inner loop under it at the
actuator rate (timing.toml), and speaks MAVLink over Zenoh.

Consumes TANDEM_SIM_STATE (the simulator's truth) or, flying on sensors (timing.toml
``sensors = "simulated"``), HIGHRES_IMU, TANDEM_MOCAP and TANDEM_SENSOR_TICK through its
estimator (:mod:`flight.navigation`, :mod:`flight.ekf`; then TANDEM_ESTIMATE goes out too);
COMMAND_LONG, the mission upload
(MISSION_COUNT / MISSION_ITEM_INT), SET_POSITION_TARGET_LOCAL_NED (go-to) and the ground's
HEARTBEAT. Publishes HIL_ACTUATOR_CONTROLS (controls[0..7] = rotor speed / rotor_speed_max,
``time_usec`` = the state it answers, lockstep flag in lockstep) for every state between
ticks too (the inner loop's correction, :mod:`flight.inner_loop`, or the tick's command held),
TANDEM_CONTROLLER_STATUS every controller tick, HEARTBEAT at 1 Hz and at once when the mode or arming changes (the lockstep
simulator's pace follows it), COMMAND_ACK, MISSION_REQUEST_INT / MISSION_ACK, STATUSTEXT.

The shell holds the transport, the wall clock and the order of events; the decisions live in
pure parts: :mod:`flight.commands` (COMMAND_LONG), :mod:`flight.rt_schedule` (when to answer,
in both clocks, and the real-time command grid with its predictor), :mod:`flight.failsafes`,
:mod:`flight.commander` (modes), :mod:`flight.mission_server` (upload) and the control laws
(:mod:`flight.laws`). All bus callbacks only enqueue; one thread runs the loop, so ticks and
commands are handled in a deterministic order. Actuator commands are published only while
armed (or as motors-off after a forced disarm in flight), so a restarted controller never
overrides a vehicle it has not armed.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time

import numpy as np

from common.geofence import FenceParams
from common.reach import Fence, ReachError, ReachLimits, check_mission
from common.realtime import request_realtime
from common.timing import TimingConfig
from common.vehicle import VehicleParams
from flight.commander import Commander
from flight.commands import (
    LoadCase,
    Refusal,
    SetGeofence,
    StartMission,
    VehicleContext,
    decode_command,
    execute,
)
from flight.estimator import state_of
from flight.failsafes import (
    ESTIMATOR,
    GCS_LOST,
    STATE_LATE,
    STATE_LOST,
    Failsafes,
    link_checks,
)
from flight.fence_guard import NONE, FenceGuard, take_action
from flight.inner_loop import InnerLoop
from flight.laws import ControlLaw
from flight.mission_server import MissionServer
from flight.model import X_PAYLOAD_POS
from flight.navigation import SENSOR_MESSAGES, SensorFeed
from flight.node_config import FlightNodeConfig
from flight.rt_schedule import CommandSchedule, Predictor, advance_timer, lockstep_answer
from flight.textlimit import RateLimiter
from messages import keys
from messages.bus import Bus
from messages.dialect import CONTROLLER_IDS, PRED_POINTS
from messages.dialect import mavlink as mav
from messages.drops import DROPS_PERIOD_S, drops_messages
from messages.fence import FenceItemError, decode_zones
from messages.frames import ned_to_zup
from messages.state import SimStateArrays, decode_sim_state
from messages.statustext import StatustextIds

LOG = logging.getLogger("tandem.fc")

INBOUND = [  # besides the state feed: TANDEM_SIM_STATE, or the sensors (flight.navigation)
    "COMMAND_LONG",
    "COMMAND_INT",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_CLEAR_ALL",
    "SET_POSITION_TARGET_LOCAL_NED",
    "HEARTBEAT",
]
QP_STATUS_IDS = {
    "solved": mav.TANDEM_QP_STATUS_SOLVED,
    "fallback_shifted": mav.TANDEM_QP_STATUS_FALLBACK_SHIFTED,
    "fallback_trim": mav.TANDEM_QP_STATUS_FALLBACK_TRIM,
}
POSITION_IGNORE_BITS = 0b111  # SET_POSITION_TARGET type_mask bits: ignore x, y, z
AIRBORNE = (mav.TANDEM_SIM_STATUS_RUNNING, mav.TANDEM_SIM_STATUS_PAUSED)
REFUSAL_TEXT_INTERVAL_S = 2.0  # s: one WARNING STATUSTEXT per refusal text at most this often


def qp_status_id(result) -> int:
    """TANDEM_QP_STATUS of a tick: NOT_RUN without a QP (disarmed, LQR), else the outcome."""
    if result is None or (result.qp_status == "not_run" and not result.fallback):
        return mav.TANDEM_QP_STATUS_NOT_RUN
    if result.status == "solved" and result.solver_fallback:
        return mav.TANDEM_QP_STATUS_SOLVED_BY_PIQP  # DAQP failed, piqp answered
    return QP_STATUS_IDS.get(result.status, mav.TANDEM_QP_STATUS_FALLBACK_TRIM)


def predicted_path(result) -> tuple[np.ndarray, int]:
    """The published prediction: payload positions (3, PRED_POINTS), zero-padded, and the
    horizon length N (points 0..N valid; 0 without a prediction)."""
    pred = np.zeros((3, PRED_POINTS))
    if result is None or result.predicted_states is None:
        return pred, 0
    path = np.asarray(result.predicted_states)[:, X_PAYLOAD_POS].T
    if path.shape[1] > PRED_POINTS:
        raise ValueError(f"prediction of {path.shape[1]} points exceeds the wire's {PRED_POINTS}")
    pred[:, : path.shape[1]] = path
    return pred, path.shape[1] - 1


class FlightNode:
    """The flight controller process; ``run()`` blocks until ``stop()``.

    ``laws`` maps names ("mpc", "lqr") to control laws (:class:`flight.laws.ControlLaw`, each
    owning its horizon); ``controller`` the one flying first. ``predict`` propagates a state
    with rotor speeds held (the real-time delay compensation). ``inner``: the fast loop under
    the laws (None: each tick's rotor speeds are held until the next tick). ``sensors``: the
    estimator fed by the simulator's sensor models (None: the fc flies on TANDEM_SIM_STATE,
    the truth; with it, it never subscribes to the truth). ``reach``: the geofence and reach
    limits missions and targets are checked against (None: unchecked). ``fence_params``: the
    uploaded geofence's parameters at start (geofence.toml; None: PX4's defaults).
    """

    def __init__(
        self,
        laws: dict[str, ControlLaw],
        controller: str,
        vehicle: VehicleParams,
        timing: TimingConfig,
        node_cfg: FlightNodeConfig,
        bus: Bus,
        predict: Predictor,
        inner: InnerLoop | None = None,
        sensors: SensorFeed | None = None,
        reach: tuple[ReachLimits, Fence] | None = None,
        fence_params: FenceParams | None = None,
    ):
        self.laws = laws
        self.controller = controller
        self.vehicle = vehicle
        self.timing = timing
        self.cfg = node_cfg
        self.bus = bus
        self.schedule = CommandSchedule(
            timing.control_period_s, node_cfg.realtime_min_lead_s, predict
        )
        self._rephase_at: float | None = None  # real time: wall time of a re-anchored tick
        self.me = keys.FLIGHT_CONTROLLER
        self.commander = Commander(node_cfg.goto_speed_m_s)
        gf = fence_params or FenceParams()
        self.fence = FenceGuard(
            gf.action, gf.max_hor_dist_m, gf.max_ver_dist_m, None if reach is None else reach[1]
        )
        self.missions = MissionServer(
            self.me.sysid,
            self.me.compid,
            self._mission_accepted,
            node_cfg.mission_item_timeout_s,
            node_cfg.mission_max_retries,
            on_fence=self._fence_uploaded,
        )
        self.u_applied = None  # the last tick's rotor speeds (8,) rad/s
        self.inner = inner
        self.sensors = sensors
        self._actuator_us = round(timing.actuator_period_s * 1e6)
        self._period_us = round(timing.control_period_s * 1e6)
        self._plan_us: int | None = None  # sim time the last tick's command took effect, us
        # real time: a tick's plan (apply_us, x, u, d) solved before its command takes effect
        self._pending_plan: tuple | None = None
        self._last_sent: tuple[int, np.ndarray] | None = None  # (time_usec, rotor speeds)
        self.stale_inner_states = 0  # real time: states too old for an inner-loop command
        self.tick = 0
        self.missed_deadlines = 0
        self.failsafes = Failsafes()
        self.motors_off_output = False
        self.sim_status = mav.TANDEM_SIM_STATUS_WAITING
        self.last_state: tuple[SimStateArrays, np.ndarray, float] | None = None  # (s, x, rx)
        self.last_tick_time_usec = None
        self.answered_time_usec = None  # state time of the last actuator command sent
        self.last_gcs_heartbeat = None
        self.home_m = None  # (3,) m: the payload at the sim's initial pose (WAITING), LAND's goal
        self.reach = reach  # (ReachLimits, Fence) of common.reach: missions and targets checked
        self._last_drops = 0.0
        self._inbox: queue.Queue = queue.Queue()
        self.rejected_messages = 0  # inbound messages a handler failed on (logged)
        self._stop = threading.Event()
        self._last_heartbeat = 0.0
        self._announced = None  # (mode, armed) of the last HEARTBEAT: a change sends one at once
        self._announced_s = float("-inf")  # when that last changed, monotonic s
        self._text_ids = StatustextIds()
        self._warned = RateLimiter(REFUSAL_TEXT_INTERVAL_S)  # refusal texts
        self.load_case_from: tuple[int, int] | None = None  # LOAD_CASE's sender: rebuild me
        state_feed = ["TANDEM_SIM_STATE"] if sensors is None else list(SENSOR_MESSAGES)
        self._subscriptions = [
            bus.subscribe([name], self._enqueue) for name in state_feed + INBOUND
        ]

    # ------------------------------------------------------------------ plumbing
    def _enqueue(self, msg, key) -> None:
        self._inbox.put((msg, time.monotonic()))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop taking messages from the bus (a node replaced by its next case's)."""
        for sub in self._subscriptions:
            sub.close()

    def answer_load_case(self, sender: tuple[int, int], error: str | None = None) -> None:
        """COMMAND_ACK of a LOAD_CASE from ``sender``: ACCEPTED by the node built for the case,
        or FAILED with ``error`` (then this node, the previous case's, is reset and flies on)."""
        result = mav.MAV_RESULT_ACCEPTED if error is None else mav.MAV_RESULT_FAILED
        if error is not None:
            self.commander.reset()
            self.failsafes = Failsafes()
            self._forget_commands()
            self.answered_time_usec = self.last_tick_time_usec = None
            self.load_case_from = None
            self._stop.clear()
            self.statustext(mav.MAV_SEVERITY_ERROR, f"fc: case not loaded: {error}")
        self.bus.publish(
            mav.MAVLink_command_ack_message(
                mav.MAV_CMD_TANDEM_LOAD_CASE, result, 0, 0, sender[0], sender[1]
            )
        )

    def statustext(self, severity: int, text: str) -> None:
        (LOG.warning if severity <= mav.MAV_SEVERITY_WARNING else LOG.info)(text)
        for msg in self._text_ids.messages(severity, text):
            self.bus.publish(msg)

    def _set_failsafe(self, flag: int, active: bool) -> bool:
        """Raise or clear one failsafe; True if that changed it."""
        self.failsafes, changed = self.failsafes.set(flag, active)
        return changed

    def _payload_position(self) -> np.ndarray:
        return np.zeros(3) if self.last_state is None else self.last_state[0].payload_pos

    def _sim_time_s(self) -> float:
        return 0.0 if self.last_state is None else self.last_state[0].time_s

    # ---------------------------------------------------------------- main loop
    def run(self) -> None:
        realtime = self.timing.mode == "realtime"
        if realtime:
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {request_realtime()}")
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
                pass
            now = time.monotonic()
            if realtime and now >= next_tick:
                self._realtime_tick()
                next_tick, skipped = advance_timer(
                    next_tick, time.monotonic(), period, self._rephase_at
                )
                self._rephase_at = None
                self.missed_deadlines += skipped
            self._housekeeping(now)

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
            self._on_state(s, state_of(s), t_rx)
        elif name == "TANDEM_SENSOR_TICK" and self.sensors is not None:
            self.sensors.on_tick(msg, t_rx)
            self._sensor_states_due(time.monotonic())
        elif name in SENSOR_MESSAGES and self.sensors is not None:
            self.sensors.on_sensor(msg)
            self._sensor_states_due(time.monotonic())
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif name in (
            "MISSION_COUNT",
            "MISSION_ITEM_INT",
            "MISSION_REQUEST_LIST",
            "MISSION_REQUEST_INT",
            "MISSION_CLEAR_ALL",
        ):
            self._publish_all(self.missions.handle(msg, time.monotonic()))
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg)
        elif name == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = t_rx
            if self._set_failsafe(GCS_LOST, False):
                self.statustext(mav.MAV_SEVERITY_NOTICE, "fc: GCS link back")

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
            self.statustext(mav.MAV_SEVERITY_WARNING, "fc: mission upload timed out")
        if now - self._last_drops >= DROPS_PERIOD_S:
            self._last_drops = now
            for msg in drops_messages(self.bus.drops):
                self.bus.publish(msg)
        announced = (self.commander.mode, self.commander.armed)
        if announced != self._announced:
            self._announced, self._announced_s = announced, now
            self._last_heartbeat = float("-inf")  # announce the change at once
        if now - self._last_heartbeat >= 1.0 / self.cfg.heartbeat_rate_hz:
            self._last_heartbeat = now
            self._publish_heartbeat()
            self.bus.publish(self.fence.status())
        state_since_s, state_gap_s = self._state_clock()
        self.failsafes, raised = link_checks(
            self.failsafes,
            now,
            self.commander.armed,
            state_since_s,
            self.last_gcs_heartbeat,
            self.cfg.state_timeout_ticks * state_gap_s,
            self.cfg.gcs_heartbeat_timeout_s,
        )
        if STATE_LOST in raised:
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                f"fc: no state for {now - self.last_state[2]:.1f}s: keeping last command",
            )
        if GCS_LOST in raised:
            acted = self.cfg.gcs_loss_action == "hold" and self.commander.fall_back_to_hold(
                self._payload_position(), self._sim_time_s()
            )
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                "fc: GCS heartbeat lost: " + ("HOLD" if acted else "continuing"),
            )

    # ------------------------------------------------------------------- ticks
    def _on_state(self, s: SimStateArrays, x: np.ndarray, t_rx: float) -> None:
        """The vehicle state of sim time ``s.time_usec`` (the truth or the estimate), ``x``
        (26,) in the paper's order: answer it (lockstep) or feed the inner loop (real time)."""
        state_us = s.time_usec
        self.sim_status = s.sim_status
        if self._set_failsafe(STATE_LOST, False):
            self.statustext(mav.MAV_SEVERITY_NOTICE, "fc: state back")
        last_us = None if self.last_state is None else self.last_state[0].time_usec
        if (
            self.commander.armed
            and last_us is not None
            and s.sim_status == mav.TANDEM_SIM_STATUS_WAITING
            and state_us < last_us
        ):
            self.commander.disarm(force=True, airborne=False)
            self._forget_commands()
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "fc: the simulator restarted: disarmed")
        if s.sim_status == mav.TANDEM_SIM_STATUS_WAITING:
            self.home_m = np.array(s.payload_pos, float)
            self.fence.set_home(self.home_m)
            if last_us is not None and state_us < last_us:  # the sim parked: answer afresh
                self.answered_time_usec = self.last_tick_time_usec = None
                self._forget_commands()
        self.schedule.observe_state(state_us, last_us)
        self.last_state = (s, x, t_rx)
        if self.timing.mode != "lockstep":
            self._realtime_actuator_step(state_us, x, t_rx)
            return
        answer = lockstep_answer(
            state_us,
            s.sim_status,
            self.answered_time_usec,
            self.last_tick_time_usec,
            self.commander.armed,
        )
        if answer == "tick" and self._between_ticks(state_us):
            self._actuator_step(state_us, x)
        elif answer == "tick":
            self._control_tick(s, state_us, x, t_rx, t_rx + self.timing.control_period_s)
        elif answer == "resend" and self._last_sent is not None:
            self._publish_actuators(*self._last_sent)

    def _between_ticks(self, state_us: int) -> bool:
        """Lockstep: a state inside the period of the last tick's command (the actuator rate
        is faster than the controller's), answered by :meth:`_actuator_step`."""
        plan = self._plan_us
        return plan is not None and 0 < state_us - plan < self._period_us

    def _actuator_step(self, state_us: int, x) -> None:
        """Lockstep, between two controller ticks: the inner loop's rotor speeds for this state
        (without an inner loop, the tick's held), or motors off after a forced disarm."""
        if self.commander.armed and self.u_applied is not None:
            step = (state_us - self._plan_us) // self._actuator_us
            active = self.inner is not None and self.inner.active
            u = self.inner.command(x, step) if active else self.u_applied
            self._publish_actuators(state_us, u)
        elif self.motors_off_output and self.sim_status in AIRBORNE:
            self._publish_actuators(state_us, np.zeros(8))

    def _realtime_actuator_step(self, state_us: int, x, t_rx: float) -> None:
        """Real time: the inner loop's rotor speeds for a state, to take effect one actuator
        period after it (the simulator holds them until then), on the plan in effect at that
        time: a tick's plan solved ahead of its command's time takes over from then. None
        once the plan's period is over (a late tick: its command holds), and none for a state
        that waited in the inbox more than two actuator periods (a starved fc working off a
        backlog: corrections for old states, applied late and in a burst, would push the wrong
        way; the last command holds, and they are counted in ``stale_inner_states``)."""
        if self.inner is None or not self.commander.armed or self.failsafes.has(STATE_LOST):
            return
        if time.monotonic() - t_rx > 2.0 * self.timing.actuator_period_s:
            self.stale_inner_states += 1
            self.warn_limited(
                "fc: inner loop: states arrive late (starved fc), corrections skipped"
            )
            return
        apply_us = state_us + self._actuator_us
        pending = self._pending_plan
        if pending is not None and apply_us >= pending[0]:
            self._pending_plan = None
            self._activate_plan(*pending)
        if not self.inner.active or self._plan_us is None:
            return
        step = max(0, (state_us - self._plan_us) // self._actuator_us)
        if step < self.inner.steps:
            self._publish_actuators(apply_us, self.inner.command(x, step))

    def _forget_commands(self) -> None:
        """No command sent yet (a restarted simulator, a reset): no schedule, no plan, and
        the laws start over (no disturbance estimate or linearization from the last flight)."""
        self.schedule.clear()
        self.u_applied = None
        self._clear_plan()
        for law in self.laws.values():
            law.reset()

    def _clear_plan(self) -> None:
        self._plan_us = self._pending_plan = None
        if self.inner is not None:
            self.inner.clear()

    def _realtime_tick(self) -> None:
        if self.last_state is None:
            return
        s, x, t_rx = self.last_state
        if self.failsafes.has(STATE_LOST):
            if self.u_applied is not None and self.commander.armed:
                self._publish_actuators(self.schedule.last[0], self.u_applied)  # last safe
            return
        state_us = s.time_usec
        plan = self.schedule.plan(
            state_us, t_rx, self.sim_status == mav.TANDEM_SIM_STATUS_WAITING, self.commander.armed
        )
        self.missed_deadlines += plan.missed
        self._control_tick(s, state_us, x, t_rx, plan.deadline_s, plan.apply_us)
        if plan.rephase_at_s is not None:
            self._rephase_at = plan.rephase_at_s
        self._check_state_age(time.monotonic() - t_rx)

    def _check_state_age(self, age_s: float) -> None:
        """Real time: the command just sent answers a state the fc received ``age_s`` ago;
        past ``realtime_max_state_age_s`` the delay has grown beyond what predicting to the
        command's time makes up for (a starved or stalled fc): DEADLINE failsafe, a running
        mission falls back to HOLD; cleared by the next timely command. (The wall time from
        receipt, not from the sim's clock: a sim that fell behind the wall clock is no
        delay, its commands are stamped in its own time.)"""
        limit = self.cfg.realtime_max_state_age_s
        running = self.sim_status == mav.TANDEM_SIM_STATUS_RUNNING
        late = self.commander.armed and running and age_s > limit
        if not self._set_failsafe(STATE_LATE, late):
            return
        if late:
            acted = self.commander.fall_back_to_hold(self._payload_position(), self._sim_time_s())
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                f"fc: state {age_s:.2f} s old (limit {limit:.2f} s): "
                + ("HOLD" if acted else "mode kept"),
            )
        else:
            self.statustext(mav.MAV_SEVERITY_NOTICE, "fc: states on time again")

    def _control_tick(
        self,
        s: SimStateArrays,
        state_us: int,
        x,
        t_rx: float,
        deadline: float,
        apply_us: int | None = None,
    ) -> None:
        """One control tick on state ``x`` of sim time ``state_us``. The command takes effect
        at ``apply_us`` (default: the state's time, as in lockstep); for a later time the
        controller solves for the state predicted there (real time)."""
        self.last_tick_time_usec = state_us
        apply_us = state_us if apply_us is None else apply_us
        t_s = apply_us * 1e-6
        if apply_us > state_us and self.schedule.sent and np.all(np.isfinite(x)):
            x = self.schedule.predict_to(
                x, state_us, apply_us, self.laws[self.controller].predictor
            )
        payload = s.payload_pos
        change = self.commander.on_tick(payload, t_s)
        if change:
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {change}")
        self._check_fence(payload, t_s)
        if self.commander.park_requested:  # a landing ended: the simulator parks the vehicle
            self.commander.park_requested = False
            self.bus.publish(
                mav.MAVLink_command_long_message(
                    *keys.SIMULATOR, mav.MAV_CMD_TANDEM_RESET, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
        result = None
        ref_now = payload
        finite = bool(np.all(np.isfinite(x)))
        if self._set_failsafe(ESTIMATOR, not finite) and not finite:
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "fc: non-finite state: last command")
        if not finite:
            u = self.u_applied
        else:
            u = None
            if self.commander.armed:
                reference = self.commander.reference_sample(t_s)
                ref_now = reference(state_us * 1e-6)[0]  # the reference at the state's time
                x_plan = None if self.inner is None else self.inner.plan_state(x)
                result = self.laws[self.controller].control(
                    x, reference, t_s, self._u_prev(), x_plan=x_plan
                )
                u = result.u
        if self.commander.armed and u is not None:
            self.u_applied = u
            self.schedule.record(apply_us, u, state_us)
            first = self._start_plan(state_us, apply_us, x if finite else None, u, x_plan)
            self._publish_actuators(apply_us, u if first is None else first)
        elif self.motors_off_output and self.sim_status in AIRBORNE:
            self._publish_actuators(apply_us, np.zeros(8))
        published = time.monotonic()
        slack = deadline - published
        if slack < 0 and self.commander.armed:
            self.missed_deadlines += 1
        self._publish_status(state_us, result, ref_now, slack, published - t_rx)
        self.tick += 1

    @property
    def trim_u(self) -> np.ndarray:
        return self.laws[self.controller].trim_u

    def _u_prev(self) -> np.ndarray:
        """The rotor speeds (8,) rad/s the plant flew over the last period: the inner loop's
        mean when it ran, else the last tick's command (trim before the first)."""
        mean = None if self.inner is None else self.inner.applied_mean()
        if mean is not None:
            return mean
        return self.u_applied if self.u_applied is not None else self.trim_u

    def _start_plan(self, state_us: int, apply_us: int, x, u, x_plan=None) -> np.ndarray | None:
        """The tick that answered the state of ``state_us`` commands ``u`` from ``apply_us``,
        planned from ``x_plan`` (the inner loop's tube nominal; None: ``x``) for state ``x``
        there (None: not finite, held without correction until the next tick). A later
        ``apply_us`` (real time) waits for its time. Returns the inner loop's command for the
        tick's first step when the plan starts now (None: ``u`` goes out as it is)."""
        plan = (apply_us, x, u, self.laws[self.controller].disturbance(), x_plan)
        if apply_us > state_us and self._plan_us is not None:
            self._pending_plan = plan
            return None
        return self._activate_plan(*plan)

    def _activate_plan(self, apply_us: int, x, u, disturbance, x_plan=None) -> np.ndarray | None:
        self._plan_us = apply_us
        if self.inner is None:
            return None
        if x is None:
            self.inner.clear()
            return None
        start = x if x_plan is None else x_plan
        answer = x if self.timing.mode == "lockstep" else None  # real time: its own steps
        return self.inner.start_tick(start, u, disturbance, x=answer)

    # ---------------------------------------------------------------- outbound
    def _sensor_states_due(self, now: float) -> None:
        """Flying on sensors: the vehicle state of every tick whose samples are in (or that
        waited long enough), as a state from the simulator would be."""
        assert self.sensors is not None
        for s, x, t_rx in self.sensors.ready(now):
            self._on_state(s, x, t_rx)
            self._publish_estimate()

    def _publish_estimate(self) -> None:
        """TANDEM_ESTIMATE when due, and a text when the motion capture is lost or back."""
        assert self.sensors is not None
        for msg in self.sensors.estimate_messages():
            self.bus.publish(msg)
        text = self.sensors.mocap_change()
        if text is not None:
            lost = "no motion capture" in text
            self.statustext(mav.MAV_SEVERITY_WARNING if lost else mav.MAV_SEVERITY_NOTICE, text)

    def _publish_actuators(self, time_usec: int, u) -> None:
        self.answered_time_usec = time_usec
        self._last_sent = (time_usec, u)
        if self.sensors is not None:
            self.sensors.command(time_usec, u)
        controls = np.zeros(16)
        controls[:8] = np.asarray(u, dtype=float) / self.vehicle.rotor_speed_max
        mode = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.commander.armed:
            mode |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        flags = mav.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if self.timing.mode == "lockstep" else 0
        self.bus.publish(
            mav.MAVLink_hil_actuator_controls_message(time_usec, controls.tolist(), mode, flags)
        )

    def _publish_status(self, state_us: int, result, ref_now, deadline_slack, latency) -> None:
        pred, horizon_len = predicted_path(result)
        self.bus.publish(
            mav.MAVLink_tandem_controller_status_message(
                time_usec=state_us,
                tick=self.tick,
                controller=CONTROLLER_IDS[self.controller],
                mode=int(self.commander.mode),
                qp_status=qp_status_id(result),
                failsafe=self.failsafes.bits,
                solve_time=0.0 if result is None else result.solve_time_s,
                iterations=0 if result is None else min(int(result.iterations), 65535),
                cost=float("nan") if result is None else result.cost,
                max_slack=0.0 if result is None else result.max_slack,
                deadline_slack=deadline_slack,
                missed_deadlines=self.missed_deadlines,
                latency=latency,
                ref_pos=np.asarray(ref_now, dtype=float).tolist(),
                horizon_len=horizon_len,
                pred_x=pred[0].tolist(),
                pred_y=pred[1].tolist(),
                pred_z=pred[2].tolist(),
            )
        )

    def _state_clock(self) -> tuple[float | None, float]:
        """(since when a state is awaited, monotonic s or None before the first; the longest
        gap between two states of a healthy simulator, s): STATE_LOST after
        state_timeout_ticks gaps. Real time: a period. Lockstep: a period at the pace the
        simulator keeps for this fc's mode (MISSION or not), waited from the later of the
        last state and the last HEARTBEAT change (mode or arming), which the simulator
        answers at once (the state of a 4 s idle tick is not late because a mission started
        1 s into it)."""
        if self.last_state is None:
            return None, self.timing.control_period_s
        if self.timing.mode != "lockstep":
            return self.last_state[2], self.timing.control_period_s
        mission = int(self.commander.mode) == mav.TANDEM_MODE_MISSION
        since = max(self.last_state[2], self._announced_s)
        return since, self.timing.lockstep_state_gap_s(mission)

    def _publish_heartbeat(self) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.commander.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            status = mav.MAV_STATE_CRITICAL if self.failsafes else mav.MAV_STATE_ACTIVE
        else:
            status = mav.MAV_STATE_STANDBY
        self.bus.publish(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_QUADROTOR,
                mav.MAV_AUTOPILOT_GENERIC,
                base,
                int(self.commander.mode),
                status,
                3,
            )
        )

    def _check_fence(self, payload, t_s: float) -> None:
        """The payload against the uploaded geofence, each tick: on a breach, GF_ACTION (not
        during a landing: the fc's last action, which a breach must not undo)."""
        was_outside = self.fence.outside
        armed = self.commander.armed and not self.commander.landing
        breach = self.fence.check(payload, t_s, armed)
        if self.fence.outside != was_outside:
            self.bus.publish(self.fence.status())
        if breach is None:
            return
        text, motors_off = take_action(breach, self.commander, self.home_m, payload, t_s)
        if motors_off:
            self.motors_off_output = True
        severity = mav.MAV_SEVERITY_INFO if breach.action == NONE else mav.MAV_SEVERITY_CRITICAL
        self.statustext(severity, f"fc: {text}")

    # ---------------------------------------------------------------- commands
    def _fence_uploaded(self, items) -> None:
        """A complete geofence upload (empty: cleared): stored, or refused with the reason
        (raises ValueError: MAV_MISSION_DENIED)."""
        try:
            zones = decode_zones(items)
        except FenceItemError as exc:
            self.warn_limited(f"fc: geofence refused: {exc}")
            raise
        airborne = self.commander.armed and self.sim_status in AIRBORNE
        error = self.fence.replace(zones, items, self._payload_position(), airborne)
        if error:
            self.warn_limited(f"fc: geofence refused: {error}")
            raise ValueError(error)
        text = f"{len(zones)} zone(s) with the box" if zones else "cleared: the box only"
        self.statustext(mav.MAV_SEVERITY_INFO, f"fc: geofence {text}")

    def _mission_accepted(self, mission) -> None:
        """A complete upload: checked against the geofence and the speed the vehicle tracks
        (common.reach; raises ReachError, a ValueError, and the mission is DENIED)."""
        if self.reach is not None:
            try:
                check_mission(
                    mission.times_s,
                    mission.positions_m,
                    mission.velocities_m_s,
                    *self.reach,
                    check_accel=False,  # (corners of a sampled CSV; the ground checks its legs)
                )
            except ReachError as exc:
                self.warn_limited(f"fc: mission refused: {exc}")
                raise
        error = self.fence.mission_error(mission)
        if error:
            self.warn_limited(f"fc: mission refused: {error}")
            raise ValueError(error)
        self.commander.set_mission(mission, self._sim_time_s())
        self.statustext(
            mav.MAV_SEVERITY_INFO,
            f"fc: mission accepted: {len(mission.times_s)} waypoints, {mission.duration_s:.1f}s",
        )

    def _ack(self, cmd, result: int, text: str = "") -> None:
        self.bus.publish(
            mav.MAVLink_command_ack_message(
                cmd.command, result, 0, 0, cmd.get_srcSystem(), cmd.get_srcComponent()
            )
        )
        if text and result != mav.MAV_RESULT_ACCEPTED:
            self.warn_limited(f"fc: {text}")
        elif text:
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {text}")

    def warn_limited(self, text: str) -> None:
        """A refusal's WARNING STATUSTEXT, each text at most once per REFUSAL_TEXT_INTERVAL_S
        (a client retrying or streaming a refused request must not flood the link); the
        COMMAND_ACKs still answer every request."""
        if self._warned.allow(text, time.monotonic()):
            self.statustext(mav.MAV_SEVERITY_WARNING, text)

    def _on_command(self, cmd) -> None:
        request = decode_command(cmd, self.me.sysid, self.me.compid, self.laws)
        if request is None:
            return
        if (
            cmd.command == mav.MAV_CMD_REQUEST_MESSAGE
            and cmd.param1 == mav.MAVLINK_MSG_ID_HEARTBEAT
        ):
            # a ground station's status: drop counters, then the heartbeat, at once
            self._last_drops = self._last_heartbeat = float("-inf")
            self._ack(cmd, mav.MAV_RESULT_ACCEPTED)
            return
        if isinstance(request, Refusal):
            self._ack(cmd, request.result, request.text)
            return
        if isinstance(request, SetGeofence):
            error = self.fence.set_params(
                request.action, request.max_hor_dist_m, request.max_ver_dist_m
            )
            self._ack(cmd, mav.MAV_RESULT_DENIED if error else mav.MAV_RESULT_ACCEPTED, error)
            return
        if isinstance(request, StartMission) and self.commander.mission is not None:
            error = self.fence.mission_error(self.commander.mission)
            if error:
                self._ack(cmd, mav.MAV_RESULT_DENIED, f"mission refused: {error}")
                return
        if isinstance(request, LoadCase):  # run() returns; the shell builds the case's node
            self.load_case_from = (cmd.get_srcSystem(), cmd.get_srcComponent())
            self._stop.set()
            return
        mode_before, armed_before = self.commander.mode, self.commander.armed
        context = VehicleContext(
            payload_pos=self._payload_position(),
            t_s=self._sim_time_s(),
            live_state=self.last_state is not None
            and bool(np.all(np.isfinite(self.last_state[1])))  # an estimate, once it has one
            and self.sim_status != mav.TANDEM_SIM_STATUS_DIVERGED,
            airborne=self.sim_status in AIRBORNE,
            controller=self.controller,
            home_m=self.home_m,
        )
        outcome = execute(request, self.commander, context)
        if outcome.controller is not None:
            self.controller = outcome.controller
        if outcome.motors_off_output is not None:
            self.motors_off_output = outcome.motors_off_output
        if outcome.reset:
            self.failsafes = Failsafes()  # a fresh start: no failsafe, no schedule
            self._forget_commands()
            self.answered_time_usec = self.last_tick_time_usec = None
        self._ack(cmd, outcome.result, outcome.text)
        if (self.commander.mode, self.commander.armed) != (mode_before, armed_before):
            armed = "armed" if self.commander.armed else "disarmed"
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {self.commander.mode.name} ({armed})")

    def _on_position_target(self, msg) -> None:
        if msg.target_system != self.me.sysid or msg.target_component not in (0, self.me.compid):
            return
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or msg.type_mask & POSITION_IGNORE_BITS:
            self.warn_limited(
                "fc: only absolute MAV_FRAME_LOCAL_NED position setpoints are supported"
            )
            return
        target = ned_to_zup([msg.x, msg.y, msg.z])
        start = self.commander.reference_position(self._payload_position(), self._sim_time_s())
        error = self.fence.target_error(start, target)
        if error:
            self.warn_limited(f"fc: GOTO {np.round(target, 3).tolist()} refused: {error}")
            return
        verdict = self.commander.goto(target, self._payload_position(), self._sim_time_s())
        if not verdict.accepted:
            self.warn_limited(f"fc: {verdict.text}")
        elif not verdict.unchanged:
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: GOTO {np.round(target, 3).tolist()}")
