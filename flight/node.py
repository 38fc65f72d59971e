"""tandem-fc process shell: ticks the controller at 5 Hz and speaks MAVLink over Zenoh.

Consumes TANDEM_SIM_STATE (the simulator's truth), COMMAND_LONG, the mission upload
(MISSION_COUNT / MISSION_ITEM_INT), SET_POSITION_TARGET_LOCAL_NED (go-to) and the ground's
HEARTBEAT. Publishes HIL_ACTUATOR_CONTROLS (controls[0..7] = rotor speed / rotor_speed_max,
``time_usec`` = the state it answers, lockstep flag in lockstep), TANDEM_CONTROLLER_STATUS
every tick, HEARTBEAT at 1 Hz, COMMAND_ACK, MISSION_REQUEST_INT / MISSION_ACK, STATUSTEXT.

Lockstep: one tick per new state. Real time: a schedule-anchored timer (next += period)
uses the newest state, counting missed deadlines. All bus callbacks only enqueue; one
thread runs the loop, so ticks and commands are handled in a deterministic order.
Actuator commands are published only while armed (or as motors-off after a forced disarm
in flight), so a restarted controller never overrides a vehicle it has not armed.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time

import numpy as np

from flight.commander import Commander, Mode
from flight.estimator import paper_state
from flight.horizon import reference_horizon
from flight.mission_server import MissionServer
from messages import keys
from messages.dialect import CONTROLLER_IDS
from messages.dialect import mavlink as mav
from messages.frames import ned_to_zup
from messages.statustext import statustext_messages

LOG = logging.getLogger("tandem.fc")

INBOUND = [
    "TANDEM_SIM_STATE",
    "COMMAND_LONG",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "HEARTBEAT",
]
QP_STATUS_IDS = {
    "solved": mav.TANDEM_QP_STATUS_SOLVED,
    "fallback_shifted": mav.TANDEM_QP_STATUS_FALLBACK_SHIFTED,
    "fallback_trim": mav.TANDEM_QP_STATUS_FALLBACK_TRIM,
}
FORCE_DISARM_MAGIC = 21196  # MAVLink's param2 for a forced disarm
POSITION_IGNORE_BITS = 0b111  # SET_POSITION_TARGET type_mask bits: ignore x, y, z
AIRBORNE = (mav.TANDEM_SIM_STATUS_RUNNING, mav.TANDEM_SIM_STATUS_PAUSED)


def _qp_status_id(result) -> int:
    """TANDEM_QP_STATUS of a tick: NOT_RUN without a QP (disarmed, LQR), else the outcome."""
    if result is None or (result.qp_status == "not_run" and not result.fallback):
        return mav.TANDEM_QP_STATUS_NOT_RUN
    return QP_STATUS_IDS.get(result.status, mav.TANDEM_QP_STATUS_FALLBACK_TRIM)


class FlightNode:
    """The flight controller process; ``run()`` blocks until ``stop()``.

    ``laws`` maps "mpc"/"lqr" to objects with ``control(x, x_ref (N+1, 26), u_prev (8,))
    -> ControlResult`` (see flight/laws.py); ``trim_x`` (26,) is the trim state.
    ``predict(x, u, duration_s) -> x`` propagates a state with rotor speeds held. In real
    time every command is stamped with the sim time it takes effect at (the next control
    period grid point at least ``realtime_min_lead_s`` after the state; the sim holds it
    until then), and the controller solves for the state predicted at that time, so
    latency jitter below the lead does not change the flight.
    """

    def __init__(
        self, laws, controller: str, trim_x, vehicle, horizon, timing, node_cfg, bus, predict
    ):
        self.laws = laws
        self.controller = controller
        self.trim_x = np.asarray(trim_x, dtype=float)
        self.vehicle = vehicle
        self.horizon = horizon
        self.timing = timing
        self.cfg = node_cfg
        self.bus = bus
        self.predict = predict
        self._sent: list[tuple[int, np.ndarray]] = []  # (apply time us, rotor speeds) sent
        self._rephase_at: float | None = None  # real time: wall time of a re-anchored tick
        self._state_interval_s = 0.02  # real time: measured spacing of published states
        self.me = keys.FLIGHT_CONTROLLER
        self.commander = Commander(node_cfg.goto_speed_m_s)
        self.missions = MissionServer(
            self.me.sysid,
            self.me.compid,
            self._mission_accepted,
            node_cfg.mission_item_timeout_s,
            node_cfg.mission_max_retries,
        )
        self.u_applied = None  # last rotor speeds sent (8,) rad/s
        self.tick = 0
        self.missed_deadlines = 0
        self.failsafe = 0
        self.motors_off_output = False
        self.sim_status = mav.TANDEM_SIM_STATUS_WAITING
        self.last_state = None  # (msg, x (26,), wall receipt time)
        self.last_tick_time_usec = None
        self.answered_time_usec = None  # state time of the last actuator command sent
        self.last_gcs_heartbeat = None
        self._inbox: queue.Queue = queue.Queue()
        self.rejected_messages = 0  # inbound messages a handler failed on (logged)
        self._stop = threading.Event()
        self._last_heartbeat = 0.0
        self._text_id = 0
        for name in INBOUND:
            bus.subscribe([name], self._enqueue)

    # ------------------------------------------------------------------ plumbing
    def _enqueue(self, msg, key) -> None:
        self._inbox.put((msg, time.monotonic()))

    def stop(self) -> None:
        self._stop.set()

    def statustext(self, severity: int, text: str) -> None:
        (LOG.warning if severity <= mav.MAV_SEVERITY_WARNING else LOG.info)(text)
        self._text_id = self._text_id % 65535 + 1
        for msg in statustext_messages(severity, text, self._text_id):
            self.bus.publish(msg)

    def _payload_position(self) -> np.ndarray:
        if self.last_state is None:
            return np.zeros(3)
        return np.asarray(self.last_state[0].payload_pos, dtype=float)

    def _sim_time_s(self) -> float:
        return 0.0 if self.last_state is None else self.last_state[0].time_usec * 1e-6

    # ---------------------------------------------------------------- main loop
    def run(self) -> None:
        realtime = self.timing.mode == "realtime"
        period = self.timing.control_period_s
        next_tick = time.monotonic() + period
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
                next_tick += period
                if self._rephase_at is not None:
                    next_tick, self._rephase_at = self._rephase_at, None
                if time.monotonic() > next_tick:  # overran: count, re-anchor after the miss
                    skipped = int((time.monotonic() - next_tick) // period) + 1
                    self.missed_deadlines += skipped
                    next_tick += skipped * period
            self._housekeeping(now)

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
            self._on_state(msg, t_rx)
        elif name == "COMMAND_LONG":
            self._on_command(msg)
        elif name in ("MISSION_COUNT", "MISSION_ITEM_INT"):
            for reply in self.missions.handle(msg, time.monotonic()):
                self.bus.publish(reply)
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg)
        elif name == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = t_rx
            if self.failsafe & mav.TANDEM_FAILSAFE_GCS_LOST:
                self.failsafe &= ~mav.TANDEM_FAILSAFE_GCS_LOST
                self.statustext(mav.MAV_SEVERITY_NOTICE, "fc: GCS link back")

    def _housekeeping(self, now: float) -> None:
        for reply in self.missions.poll(now):
            self.bus.publish(reply)
            if reply.get_type() == "MISSION_ACK":
                self.statustext(mav.MAV_SEVERITY_WARNING, "fc: mission upload timed out")
        if now - self._last_heartbeat >= 1.0 / self.cfg.heartbeat_rate_hz:
            self._last_heartbeat = now
            self._publish_heartbeat()
        stale_after = self.cfg.state_timeout_ticks * self.timing.control_period_s
        state_age = None if self.last_state is None else now - self.last_state[2]
        lost = self.commander.armed and state_age is not None and state_age > stale_after
        if lost and not self.failsafe & mav.TANDEM_FAILSAFE_STATE_LOST:
            self.failsafe |= mav.TANDEM_FAILSAFE_STATE_LOST
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                f"fc: no state for {state_age:.1f}s: keeping last command",
            )
        gcs_quiet = (
            self.last_gcs_heartbeat is not None
            and now - self.last_gcs_heartbeat > self.cfg.gcs_heartbeat_timeout_s
        )
        if gcs_quiet and not self.failsafe & mav.TANDEM_FAILSAFE_GCS_LOST:
            self.failsafe |= mav.TANDEM_FAILSAFE_GCS_LOST
            acted = self.cfg.gcs_loss_action == "hold" and self.commander.gcs_lost(
                self._payload_position(), self._sim_time_s()
            )
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                "fc: GCS heartbeat lost: " + ("HOLD" if acted else "continuing"),
            )

    # ------------------------------------------------------------------- ticks
    def _on_state(self, msg, t_rx: float) -> None:
        self.sim_status = msg.sim_status
        x = paper_state(
            np.asarray(msg.quad_pos, float).reshape(2, 3),
            np.asarray(msg.quad_vel, float).reshape(2, 3),
            np.asarray(msg.quad_q, float).reshape(2, 4),
            np.asarray(msg.quad_rates, float).reshape(2, 3),
            np.asarray(msg.payload_pos, float),
            np.asarray(msg.payload_vel, float),
        )
        if self.failsafe & mav.TANDEM_FAILSAFE_STATE_LOST:
            self.failsafe &= ~mav.TANDEM_FAILSAFE_STATE_LOST
            self.statustext(mav.MAV_SEVERITY_NOTICE, "fc: state back")
        if (
            self.commander.armed
            and self.last_state is not None
            and msg.sim_status == mav.TANDEM_SIM_STATUS_WAITING
            and msg.time_usec < self.last_state[0].time_usec
        ):
            self.commander.disarm(force=True, airborne=False)
            self._sent.clear()
            self.u_applied = None
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "fc: the simulator restarted: disarmed")
        if self.last_state is not None and msg.time_usec > self.last_state[0].time_usec:
            gap = (msg.time_usec - self.last_state[0].time_usec) * 1e-6
            self._state_interval_s = min(gap, self.timing.control_period_s)
        self.last_state = (msg, x, t_rx)
        if self.timing.mode != "lockstep":
            return
        if msg.time_usec != self.answered_time_usec:
            # A new state, or a re-published one that now needs an answer (armed since).
            if msg.time_usec != self.last_tick_time_usec or self.commander.armed:
                deadline = t_rx + self.timing.control_period_s
                self._control_tick(msg, x, t_rx, deadline)
        elif msg.sim_status == mav.TANDEM_SIM_STATUS_PAUSED and self.commander.armed:
            # our answer to this state was lost: the sim waits for it, send it again
            self._publish_actuators(self._sent[-1][0], self._sent[-1][1])

    def _realtime_tick(self) -> None:
        if self.last_state is None:
            return
        msg, x, t_rx = self.last_state
        if self.failsafe & mav.TANDEM_FAILSAFE_STATE_LOST:
            if self.u_applied is not None and self.commander.armed:
                self._publish_actuators(self._sent[-1][0], self.u_applied)  # last safe command
            return
        period_us = self.timing.control_period_us
        rephase = False
        if self.sim_status == mav.TANDEM_SIM_STATUS_WAITING or not self._sent:
            apply_us = msg.time_usec  # the first command starts the physics at once
            deadline = t_rx + self.timing.control_period_s
            rephase = self.commander.armed
        else:
            # one command per period, each taking over from the last; if the state is too
            # recent for that (the sim fell behind the wall clock), the next period that
            # leaves the minimum lead: the last command then holds longer (a missed deadline)
            earliest = msg.time_usec + round(self.cfg.realtime_min_lead_s * 1e6)
            apply_us = self._sent[-1][0] + period_us
            if apply_us < earliest:
                apply_us += -(-(earliest - apply_us) // period_us) * period_us
                self.missed_deadlines += 1
                rephase = True
            elif apply_us - earliest >= period_us + round(self._state_interval_s * 1e6):
                # the sim fell behind the wall clock: the lead grew by a stall; take the
                # earliest grid point again (it replaces the one held) and re-anchor
                apply_us -= ((apply_us - earliest) // period_us) * period_us
                rephase = True
            deadline = t_rx + (apply_us - msg.time_usec) * 1e-6
        self._control_tick(msg, x, t_rx, deadline, apply_us)
        if rephase:
            # re-anchor the timer to the sim clock: tick when the sim is one minimum lead
            # (plus a state interval) before the next command's time
            lead = self.cfg.realtime_min_lead_s + self._state_interval_s
            self._rephase_at = t_rx + (apply_us + period_us - msg.time_usec) * 1e-6 - lead

    def _predict_to(self, x, t_from_us: int, t_to_us: int):
        """State at ``t_to_us`` from ``x`` at ``t_from_us``, replaying the rotor speeds the
        sim holds: the commands already sent, each from its application time."""
        u = self._sent[0][1]
        for t_apply, u_cmd in self._sent:
            if t_apply <= t_from_us:
                u = u_cmd
        t = t_from_us
        for t_apply, u_cmd in self._sent:
            if t < t_apply < t_to_us:
                x = self.predict(x, u, (t_apply - t) * 1e-6)
                t, u = t_apply, u_cmd
        return self.predict(x, u, (t_to_us - t) * 1e-6) if t_to_us > t else x

    def _control_tick(
        self, msg, x, t_rx: float, deadline: float, apply_us: int | None = None
    ) -> None:
        """One control tick on state ``x`` of sim time ``msg.time_usec``. The command takes
        effect at ``apply_us`` (default: the state's time, as in lockstep); for a later time
        the controller solves for the state predicted there (real time)."""
        self.last_tick_time_usec = msg.time_usec
        apply_us = msg.time_usec if apply_us is None else apply_us
        t_state_s = msg.time_usec * 1e-6
        t_s = apply_us * 1e-6
        if apply_us > msg.time_usec and self._sent and np.all(np.isfinite(x)):
            x = self._predict_to(x, msg.time_usec, apply_us)
        payload = np.asarray(msg.payload_pos, dtype=float)
        change = self.commander.on_tick(payload, t_s)
        if change:
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {change}")
        result = None
        ref_now = payload
        if not np.all(np.isfinite(x)):
            if not self.failsafe & mav.TANDEM_FAILSAFE_ESTIMATOR:
                self.statustext(mav.MAV_SEVERITY_CRITICAL, "fc: non-finite state: last command")
            self.failsafe |= mav.TANDEM_FAILSAFE_ESTIMATOR
            u = self.u_applied
        else:
            self.failsafe &= ~mav.TANDEM_FAILSAFE_ESTIMATOR
            u = None
            if self.commander.armed:
                sample = self.commander.reference_sample(t_s)
                x_ref = reference_horizon(
                    sample, t_s, self.horizon, self.timing.control_period_s, self.trim_x
                )
                ref_now = sample(t_state_s)[0]  # the reference at the state's own time
                u_prev = self.u_applied if self.u_applied is not None else self.trim_u
                result = self.laws[self.controller].control(x, x_ref, u_prev)
                u = result.u
        if self.commander.armed and u is not None:
            self.u_applied = u
            self._sent = [c for c in self._sent if c[0] >= msg.time_usec - 10**6]
            self._sent.append((apply_us, u))
            self._publish_actuators(apply_us, u)
        elif self.motors_off_output and self.sim_status in AIRBORNE:
            self._publish_actuators(apply_us, np.zeros(8))
        published = time.monotonic()
        slack = deadline - published
        if slack < 0 and self.commander.armed:
            self.missed_deadlines += 1
        self._publish_status(msg, result, ref_now, slack, published - t_rx)
        self.tick += 1

    @property
    def trim_u(self) -> np.ndarray:
        return self.laws[self.controller].trim_u

    # ---------------------------------------------------------------- outbound
    def _publish_actuators(self, time_usec: int, u) -> None:
        self.answered_time_usec = time_usec
        controls = np.zeros(16)
        controls[:8] = np.asarray(u, dtype=float) / self.vehicle.rotor_speed_max
        mode = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.commander.armed:
            mode |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        flags = mav.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if self.timing.mode == "lockstep" else 0
        self.bus.publish(
            mav.MAVLink_hil_actuator_controls_message(time_usec, controls.tolist(), mode, flags)
        )

    def _publish_status(self, state_msg, result, ref_now, deadline_slack, latency) -> None:
        pred = np.zeros((3, 16))
        horizon_len = 0
        if result is not None and result.predicted_states is not None:
            path = result.predicted_states[:, [0, 2, 4]].T
            horizon_len = min(path.shape[1], 16) - 1
            pred[:, : horizon_len + 1] = path[:, : horizon_len + 1]
        self.bus.publish(
            mav.MAVLink_tandem_controller_status_message(
                time_usec=state_msg.time_usec,
                tick=self.tick,
                controller=CONTROLLER_IDS[self.controller],
                mode=int(self.commander.mode),
                qp_status=_qp_status_id(result),
                failsafe=self.failsafe,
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

    def _publish_heartbeat(self) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.commander.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            status = mav.MAV_STATE_CRITICAL if self.failsafe else mav.MAV_STATE_ACTIVE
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

    # ---------------------------------------------------------------- commands
    def _mission_accepted(self, mission) -> None:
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
        if text:
            self.statustext(
                mav.MAV_SEVERITY_WARNING
                if result != mav.MAV_RESULT_ACCEPTED
                else mav.MAV_SEVERITY_INFO,
                f"fc: {text}",
            )

    def _on_command(self, cmd) -> None:
        if cmd.target_system != self.me.sysid or cmd.target_component not in (0, self.me.compid):
            return
        params = (
            cmd.param1,
            cmd.param2,
            cmd.param3,
            cmd.param4,
            cmd.param5,
            cmd.param6,
            cmd.param7,
        )
        if not all(math.isfinite(p) for p in params):
            self._ack(cmd, mav.MAV_RESULT_DENIED, "command with non-finite parameters refused")
            return
        t_s, payload = self._sim_time_s(), self._payload_position()
        mode_before, armed_before = self.commander.mode, self.commander.armed
        if cmd.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if cmd.param1 >= 0.5:
                if self.last_state is None or self.sim_status == mav.TANDEM_SIM_STATUS_DIVERGED:
                    self._ack(
                        cmd,
                        mav.MAV_RESULT_TEMPORARILY_REJECTED,
                        "arming needs a live, undiverged simulator state",
                    )
                    return
                verdict = self.commander.arm(payload, t_s)
                if verdict.accepted:
                    self.motors_off_output = False
            else:
                force = round(cmd.param2) == FORCE_DISARM_MAGIC
                airborne = self.sim_status in AIRBORNE
                verdict = self.commander.disarm(force, airborne)
                if verdict.accepted and armed_before and airborne:
                    self.motors_off_output = True
        elif cmd.command == mav.MAV_CMD_DO_SET_MODE:
            wanted = round(cmd.param2)
            if wanted == Mode.HOLD:
                verdict = self.commander.hold(payload, t_s)
            elif wanted == Mode.MISSION:
                verdict = self.commander.start_mission(t_s)
            else:
                self._ack(cmd, mav.MAV_RESULT_DENIED, f"mode {wanted} cannot be selected")
                return
        elif cmd.command == mav.MAV_CMD_MISSION_START:
            verdict = self.commander.start_mission(t_s)
        elif cmd.command == mav.MAV_CMD_TANDEM_SET_CONTROLLER:
            names = {v: k for k, v in CONTROLLER_IDS.items()}
            name = names.get(round(cmd.param1))
            if name is None or name not in self.laws:
                self._ack(cmd, mav.MAV_RESULT_DENIED, f"unknown controller {cmd.param1}")
                return
            if name != self.controller:
                self.controller = name
                self._ack(cmd, mav.MAV_RESULT_ACCEPTED, f"controller {name.upper()}")
            else:
                self._ack(cmd, mav.MAV_RESULT_ACCEPTED)
            return
        else:
            self._ack(cmd, mav.MAV_RESULT_UNSUPPORTED)
            return
        result = (
            mav.MAV_RESULT_ACCEPTED
            if verdict.accepted
            else (mav.MAV_RESULT_DENIED if verdict.denied else mav.MAV_RESULT_FAILED)
        )
        self._ack(cmd, result, verdict.text)
        if (self.commander.mode, self.commander.armed) != (mode_before, armed_before):
            armed = "armed" if self.commander.armed else "disarmed"
            self.statustext(mav.MAV_SEVERITY_INFO, f"fc: {self.commander.mode.name} ({armed})")

    def _on_position_target(self, msg) -> None:
        if msg.target_system != self.me.sysid or msg.target_component not in (0, self.me.compid):
            return
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or msg.type_mask & POSITION_IGNORE_BITS:
            self.statustext(
                mav.MAV_SEVERITY_WARNING,
                "fc: only absolute MAV_FRAME_LOCAL_NED position setpoints are supported",
            )
            return
        target = ned_to_zup([msg.x, msg.y, msg.z])
        verdict = self.commander.goto(target, self._payload_position(), self._sim_time_s())
        self.statustext(
            mav.MAV_SEVERITY_INFO if verdict.accepted else mav.MAV_SEVERITY_WARNING,
            f"fc: GOTO {np.round(target, 3).tolist()}"
            if verdict.accepted
            else f"fc: {verdict.text}",
        )
