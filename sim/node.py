"""tandem-sim process shell: owns the clock, steps the plant, talks MAVLink over Zenoh.

Consumes HIL_ACTUATOR_CONTROLS (controls[0..7] = rotor speed / rotor_speed_max, the
armed flag in ``mode``, ``time_usec`` = the state tick it answers), COMMAND_LONG
MAV_CMD_REQUEST_MESSAGE (param1 = TANDEM_PLANT, or HEARTBEAT: a ground station's status),
MAV_CMD_TANDEM_RESET (park), MAV_CMD_TANDEM_SET_PACE (tandem-mavlink's clients) and
MAV_CMD_TANDEM_LOAD_CASE (a warm campaign stack's next case: sim.toml read again, the
simulator started over as a fresh one, parked) and the fc's HEARTBEAT (its mode sets the
lockstep pace). Publishes TANDEM_SIM_STATE (every lockstep tick, or at
``node.state_rate_hz`` in real time), TANDEM_TRUTH_SAMPLES (the truth at
``node.truth_rate_hz`` while the physics runs, both clocks: every 8 samples in real time
and during a lockstep mission, per lockstep tick otherwise), TANDEM_PLANT (the vehicle it
integrates: at start and on request), HEARTBEAT at ``node.heartbeat_rate_hz`` and
STATUSTEXT for events. With timing.toml ``sensors = "simulated"`` also the sensor models'
frames (:mod:`sim.sensors`, wire form :mod:`messages.sensors`): HIGHRES_IMU per quad and
sample, TANDEM_MOCAP when a capture is delivered, and a TANDEM_SENSOR_TICK right before every
TANDEM_SIM_STATE (lockstep: each step's IMU samples in (t_prev, t_now] and the frames
delivered by t_now, then the tick, then the state; while WAITING each state re-publication
also sends one fresh frame of the parked pose). The fc answers the tick as it does the state
(the same time_usec); in truth mode nothing of this is sent.

Lockstep: the state of step k is published, and the next actuator period (timing.toml
``actuator_rate_hz``: 10 ms by default, the fc's inner loop; a whole control period with the
paper's held commands) is integrated only once the command answering step k arrives. A missing command is reported
(STATUSTEXT + log) and the sim pauses, re-publishing the paused state so a restarted
controller can pick it up; it never invents thrust. Physics starts with the first armed
command; until then the vehicle hangs at trim (status WAITING).

The shell holds the transport, the wall clock and the loops; which commands count is
:mod:`sim.commands`, how sim time follows wall time is :mod:`sim.pacing`, the state's wire
form is :func:`messages.state.encode_sim_state`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import numpy as np

from common.config import ConfigError
from common.realtime import request_realtime
from common.timing import TimingConfig
from common.vehicle import VehicleParams
from messages import keys
from messages.bus import Bus
from messages.dialect import mavlink as mav
from messages.drops import DROPS_PERIOD_S, drops_messages
from messages.sensors import SensorTick, encode_imus, encode_mocap, encode_sensor_tick
from messages.state import SimStateArrays, encode_sim_state
from messages.statustext import StatustextIds
from sim.commands import (
    LoadCaseRequest,
    MessageRequest,
    PaceRequest,
    ResetRequest,
    accept_command,
    decode_sim_command,
)
from sim.config import NodeConfig, load_sim_config
from sim.pacing import LockstepPacer, PaceCap, PendingCommands, late_report_due
from sim.plant import Plant, PlantState, StateSamples, TruthSamples
from sim.sensors import SensorSuite
from sim.truth import TruthBuffer, plant_message, truth_messages

LOG = logging.getLogger("tandem.sim")

IDLE_REPUBLISH_S = 0.2  # wall-clock period of state re-publication while waiting or paused
FC_CHANGED = object()  # lockstep: put in the command queue when the fc's mode or arming changes
PARK = object()  # lockstep: put in the command queue with a RESET / LOAD_CASE (wakes the loop)
REALTIME_SLICE_S = 0.005  # real time: integration slice; commands take effect between slices


def wire_state(s: PlantState, tick: int, sim_status: int) -> SimStateArrays:
    """The TANDEM_SIM_STATE content of a plant snapshot (time rounded to whole us)."""
    return SimStateArrays(
        time_usec=round(s.time_s * 1e6),
        tick=tick,
        quad_pos=s.quad_pos,
        quad_vel=s.quad_vel,
        quad_q=s.quad_q,
        quad_rates=s.quad_rates,
        payload_pos=s.payload_pos,
        payload_vel=s.payload_vel,
        cable_tension=s.cable_tension,
        cable_taut=s.cable_taut,
        rotor_speed=s.rotor_speed,
        sim_status=sim_status,
    )


class SimNode:
    """The simulator process: ``run()`` blocks until ``stop()``."""

    def __init__(
        self,
        plant: Plant,
        vehicle: VehicleParams,
        timing: TimingConfig,
        node_cfg: NodeConfig,
        bus: Bus,
        config_dir=None,
    ):
        self.vehicle = vehicle
        self.timing = timing
        self.bus = bus
        self.config_dir = config_dir  # where MAV_CMD_TANDEM_LOAD_CASE re-reads sim.toml
        self._stop = threading.Event()
        self._commands: queue.Queue = queue.Queue()
        self._last_heartbeat = 0.0
        self._text_ids = StatustextIds()
        self._start_case(plant, node_cfg)
        bus.subscribe(["HIL_ACTUATOR_CONTROLS"], self._on_command, sender=keys.FLIGHT_CONTROLLER)
        self._reset = threading.Event()  # RESET / LOAD_CASE: park at the loop's next turn
        self._reset_request: ResetRequest | LoadCaseRequest | None = None
        self._mission = False  # the fc flies a mission (lockstep: mission pace, else idle pace)
        self._fc_announced = None  # (custom_mode, armed) of the fc's last HEARTBEAT
        self._pace_changed = threading.Event()  # the mission flag changed, or stop: pace anew
        self._pace_cap = PaceCap()  # MAV_CMD_TANDEM_SET_PACE (tandem-mavlink's clients)
        self._last_drops = 0.0
        bus.subscribe(["COMMAND_LONG"], self._on_command_long)
        bus.subscribe(["HEARTBEAT"], self._on_fc_heartbeat, keys.FLIGHT_CONTROLLER)

    def _start_case(self, plant: Plant, node_cfg: NodeConfig) -> None:
        """Everything a flight changes, as at a fresh start: ``plant`` (at its initial pose,
        its seeds), its sensor models, the tick, the status, the counters and the truth not
        yet published. ValueError (nothing changed) for a truth rate that does not divide the
        control period or sensor rates that do not fit timing.toml."""
        timing = self.timing
        truth_period_s = 1.0 / node_cfg.truth_rate_hz
        per_tick = timing.control_period_s / truth_period_s
        if abs(per_tick - round(per_tick)) > 1e-9:
            raise ValueError(
                f"sim.toml node.truth_rate_hz = {node_cfg.truth_rate_hz} Hz must divide the "
                f"control period ({timing.control_period_s} s) into whole samples"
            )
        # timing.toml sensors = "simulated": the sensor models (sim.toml [sensors]) and the
        # plant's samples on the IMU grid not yet measured; frames counted for the next tick
        sensors: SensorSuite | None = None
        if timing.sensors == "simulated":
            plant.config.sensors.check_timing(timing)
            sensors = SensorSuite(plant.config.sensors, plant.params.gravity)
        self.plant, self.node_cfg, self._truth_period_s = plant, node_cfg, truth_period_s
        self._sensors = sensors
        self._sensed: list[StateSamples] = []
        self._imu_since_tick = self._mocap_since_tick = 0
        self._truth: list[PlantState] = []  # real time: samples not yet published
        self._truth_buffer = TruthBuffer()  # lockstep: samples not yet published
        self.tick = 0
        self.status = mav.TANDEM_SIM_STATUS_WAITING
        self.rejected_commands = 0
        self.stale_commands = 0
        self.late_commands = 0  # real time: commands that arrived after their time_usec

    def _load_case(self) -> None:
        """MAV_CMD_TANDEM_LOAD_CASE: sim.toml of :attr:`config_dir` read again (the next
        campaign case's) and started as a fresh simulator would be; its kernels compiled
        (already in this process: fast). ConfigError or ValueError: the previous case is
        kept."""
        sim_cfg = load_sim_config(self.config_dir)
        plant = Plant(self.vehicle, sim_cfg)
        self._start_case(plant, sim_cfg.node)
        plant.compile_kernels(recorded=self._sensors is not None)
        if self._sensors is not None:
            self._sensors.compile_kernels()
        self.publish_plant()

    # ------------------------------------------------------------------ inbound
    def _on_command(self, msg, key) -> None:
        self._commands.put(msg)

    def _on_command_long(self, msg, key) -> None:
        """COMMAND_LONG for the simulator (:func:`sim.commands.decode_sim_command`), on the bus
        thread: a reset is handed to the loop (it parks, then acks); a request for TANDEM_PLANT
        is acked and answered at once, one for HEARTBEAT by the drop counters and the heartbeat at
        the loop's next beat, any other message id is UNSUPPORTED."""
        request = decode_sim_command(msg, *keys.SIMULATOR)
        if isinstance(request, ResetRequest | LoadCaseRequest):
            self._reset_request = request
            self._reset.set()
            self._pace_changed.set()  # parks now: not after an idle-paced step's wall time
            if self.timing.mode == "lockstep":
                self._commands.put(PARK)
        elif isinstance(request, PaceRequest):
            error = request.error()
            if error is None:
                self._pace_cap.set(request.pace, request.lease_s, time.monotonic())
            else:
                LOG.warning("sim: MAV_CMD_TANDEM_SET_PACE refused: %s", error)
            self.bus.publish(
                mav.MAVLink_command_ack_message(
                    command=msg.command,
                    result=mav.MAV_RESULT_ACCEPTED if error is None else mav.MAV_RESULT_DENIED,
                    target_system=request.sender[0],
                    target_component=request.sender[1],
                )
            )
        elif isinstance(request, MessageRequest):
            heartbeat = request.message_id == mav.MAVLINK_MSG_ID_HEARTBEAT
            wanted = heartbeat or request.message_id == mav.MAVLINK_MSG_ID_TANDEM_PLANT
            self.bus.publish(
                mav.MAVLink_command_ack_message(
                    command=msg.command,
                    result=mav.MAV_RESULT_ACCEPTED if wanted else mav.MAV_RESULT_UNSUPPORTED,
                    target_system=request.sender[0],
                    target_component=request.sender[1],
                )
            )
            if heartbeat:  # a ground station's status: drop counters, then the heartbeat
                self._last_drops = self._last_heartbeat = float("-inf")
            elif wanted:
                self.publish_plant()

    def _on_fc_heartbeat(self, msg, key) -> None:
        """Bus thread: a bool the loop only reads (its pace while no mission runs). The fc's
        HEARTBEAT names its mode (custom_mode) and arming and goes out at once when either
        changes: one frame per change, not the controller status of every tick. A change
        wakes the lockstep loop (:data:`FC_CHANGED`, :attr:`_pace_changed`), so a flight
        starts at the next state instead of after an idle pace's period or a re-publication
        period (up to 0.2 s of wall time per flight start, measured)."""
        announced = (msg.custom_mode, bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED))
        if announced == self._fc_announced:
            return
        self._fc_announced = announced
        mission = msg.custom_mode == mav.TANDEM_MODE_MISSION
        if mission != self._mission:
            self._mission = mission
            self._pace_changed.set()
        if self.timing.mode == "lockstep":
            self._commands.put(FC_CHANGED)

    def _park_if_asked(self) -> bool:
        """Back to the initial pose at rest, WAITING (as before the first arm), diverged or
        not, with the case of sim.toml read again after a LOAD_CASE; True when it parked."""
        if not self._reset.is_set():
            return False
        self._reset.clear()
        request = self._reset_request
        self.flush_truth()  # (lockstep) the samples from before the reset
        result, text = mav.MAV_RESULT_ACCEPTED, "sim: reset: parked at the initial pose (WAITING)"
        command = mav.MAV_CMD_TANDEM_RESET
        if isinstance(request, LoadCaseRequest):
            command, text = mav.MAV_CMD_TANDEM_LOAD_CASE, "sim: case loaded: parked (WAITING)"
            try:
                self._load_case()
            except (ConfigError, ValueError) as exc:
                result, text = mav.MAV_RESULT_FAILED, f"sim: case not loaded: {exc}"
        if command == mav.MAV_CMD_TANDEM_RESET or result != mav.MAV_RESULT_ACCEPTED:
            self.plant.reset()
            if self._sensors is not None:  # seeds and biases as at a fresh start
                self._sensors.reset()
                self._sensed.clear()
                self._imu_since_tick = self._mocap_since_tick = 0
            self.status = mav.TANDEM_SIM_STATUS_WAITING
            self.tick = 0
        while not self._commands.empty():
            self._commands.get_nowait()
        self._fc_announced = None  # the fc's next HEARTBEAT re-sends the parked state at once
        accepted = result == mav.MAV_RESULT_ACCEPTED
        self.statustext(mav.MAV_SEVERITY_NOTICE if accepted else mav.MAV_SEVERITY_ERROR, text)
        self.publish_state()  # before the ack: a state heard after it is the parked one
        assert request is not None
        sysid, compid = request.sender
        self.bus.publish(
            mav.MAVLink_command_ack_message(
                command=command, result=result, target_system=sysid, target_component=compid
            )
        )
        return True

    def _accepted(self, msg) -> np.ndarray | None:
        """Rotor speeds (8,) rad/s a command asks for, or None when it is to be ignored:
        after divergence, disarmed before the physics started, or unusable (counted)."""
        verdict = accept_command(self.status, msg.controls, msg.mode, self.vehicle.rotor_speed_max)
        if verdict.rejected:
            self.rejected_commands += 1
            self.statustext(
                mav.MAV_SEVERITY_WARNING, "sim: rejected non-finite/out-of-range command"
            )
        return verdict.rotor_speed

    # ----------------------------------------------------------------- outbound
    def statustext(self, severity: int, text: str) -> None:
        LOG.warning(text) if severity <= mav.MAV_SEVERITY_WARNING else LOG.info(text)
        for msg in self._text_ids.messages(severity, text):
            self.bus.publish(msg)

    def publish_plant(self) -> None:
        self.bus.publish(plant_message(self.plant, round(self.plant.state().time_s * 1e6)))

    def publish_truth(self, samples: TruthSamples) -> None:
        for msg in truth_messages(samples, round(self._truth_period_s * 1e6)):
            self.bus.publish(msg)

    def flush_truth(self, full_only: bool = False) -> None:
        """Lockstep: publish the buffered truth samples (all, or whole frames only)."""
        samples = self._truth_buffer.take(full_only)
        if samples is not None:
            self.publish_truth(samples)

    def publish_state(self) -> None:
        """TANDEM_SIM_STATE now; with sensors, a TANDEM_SENSOR_TICK right before it (while
        WAITING after one fresh motion-capture frame of the parked pose)."""
        state = self.plant.published_state()
        if self._sensors is not None:
            if self.status == mav.TANDEM_SIM_STATUS_WAITING:
                self._publish_mocap([self._sensors.parked(self.plant.state())])
            self.bus.publish(
                encode_sensor_tick(
                    SensorTick(
                        round(state.time_s * 1e6), self.tick, self.status,
                        self._imu_since_tick, self._mocap_since_tick,
                    )
                )
            )  # fmt: skip
            self._imu_since_tick = self._mocap_since_tick = 0
        self.bus.publish(encode_sim_state(wire_state(state, self.tick, self.status)))

    def publish_sensors(self) -> None:
        """The sensor frames of the plant's samples since the last call: every HIGHRES_IMU
        (time order, quad 1 then quad 2), then the TANDEM_MOCAP frames delivered by now
        (capture + latency <= sim time now); counted for the next tick."""
        if self._sensors is None:
            return
        now_us = round(self.plant.time_s * 1e6)
        frames = []
        for sensed in self._sensed:
            imu, mocap = self._sensors.measure(sensed, now_us)
            self.bus.publish_batch(encode_imus(imu))  # one put per step (Bus.publish_batch)
            self._imu_since_tick += len(imu)
            frames += mocap
        self._sensed.clear()
        self._publish_mocap(frames + self._sensors.due(now_us))

    def _publish_mocap(self, frames) -> None:
        for frame in frames:
            self.bus.publish(encode_mocap(frame))
        self._mocap_since_tick += len(frames)

    def _heartbeat_due(self) -> None:
        now = time.monotonic()
        if now - self._last_drops >= DROPS_PERIOD_S:
            self._last_drops = now
            for msg in drops_messages(self.bus.drops):
                self.bus.publish(msg)
        if now - self._last_heartbeat < 1.0 / self.node_cfg.heartbeat_rate_hz:
            return
        self._last_heartbeat = now
        state = {
            mav.TANDEM_SIM_STATUS_WAITING: mav.MAV_STATE_STANDBY,
            mav.TANDEM_SIM_STATUS_RUNNING: mav.MAV_STATE_ACTIVE,
            mav.TANDEM_SIM_STATUS_PAUSED: mav.MAV_STATE_CRITICAL,
            mav.TANDEM_SIM_STATUS_DIVERGED: mav.MAV_STATE_EMERGENCY,
        }[self.status]
        self.bus.publish(
            mav.MAVLink_heartbeat_message(
                type=mav.MAV_TYPE_GENERIC,
                autopilot=mav.MAV_AUTOPILOT_INVALID,
                base_mode=0,
                custom_mode=self.status,
                system_status=state,
                mavlink_version=3,
            )
        )

    # --------------------------------------------------------------- stepping
    def _integrate(self, omega: np.ndarray | None, duration_s: float) -> TruthSamples | None:
        """Hold ``omega`` (None: keep the current rotor speeds) for ``duration_s`` (one
        actuator period in lockstep; one slice in real time, whose samples
        :meth:`_sample_realtime` collects); a divergence ends the flight with a report.

        Lockstep: the period's truth samples are returned, for the caller to publish after
        the next state (the fc waits for the state, nobody waits for the truth: off the
        critical path); at a divergence they go out here with any buffered ones, before its
        report, as they did."""
        if omega is not None:
            self.plant.set_rotor_speeds(omega)
        samples = None
        sensors = self._sensors
        if self.timing.mode == "lockstep":
            if sensors is None:
                divergence, samples = self.plant.advance_sampled(duration_s, self._truth_period_s)
            else:  # the same physics and truth samples, and the states on the IMU grid
                divergence, sensed, samples = self.plant.advance_recorded(
                    duration_s, sensors.imu_rate_hz, self._truth_period_s
                )
                self._sensed.append(sensed)
            if divergence is not None and samples is not None:
                self._truth_buffer.add(samples)
                self.flush_truth()
                samples = None
        elif sensors is None:
            divergence = self.plant.advance(duration_s)
        else:
            divergence, sensed, _ = self.plant.advance_recorded(duration_s, sensors.imu_rate_hz)
            self._sensed.append(sensed)
        if divergence is not None:
            self.status = mav.TANDEM_SIM_STATUS_DIVERGED
            self.statustext(
                mav.MAV_SEVERITY_CRITICAL,
                f"DIVERGED t={divergence.time_s:.3f}s: {divergence.reason}",
            )
        return samples

    def _sample_realtime(self, slices_per_truth: int) -> None:
        """Real time: keep the truth every ``slices_per_truth`` slices of sim time; publish
        every 8 samples, and what is left when the physics stops (divergence)."""
        s = self.plant.state()
        steps = round(s.time_s / REALTIME_SLICE_S)
        if steps % slices_per_truth == 0 and self.plant.diverged is None:
            self._truth.append(s)
        if len(self._truth) >= 8 or (self.plant.diverged is not None and self._truth):
            self.publish_truth(
                TruthSamples(
                    np.array([x.time_s for x in self._truth]),
                    np.array([x.payload_pos for x in self._truth]),
                    np.array([x.quad_pos for x in self._truth]),
                )
            )
            self._truth.clear()

    def stop(self) -> None:
        self._stop.set()
        self._pace_changed.set()

    def run(self) -> None:
        # before the first state: the first slice must not stall
        self.plant.compile_kernels(recorded=self._sensors is not None)
        if self._sensors is not None:
            self._sensors.compile_kernels()
        self.publish_plant()
        if self.timing.mode == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()

    def _run_lockstep(self) -> None:
        period = self.timing.actuator_period_s
        pacers = {  # mission pace / idle pace when no mission runs (both timing.toml)
            True: LockstepPacer(self.timing.speed_factor),
            False: LockstepPacer(self.timing.idle_speed_factor),
        }
        self.publish_state()
        waited_since = time.monotonic()
        last_publish = waited_since
        while not self._stop.is_set():
            self._heartbeat_due()
            if self._park_if_asked():
                waited_since = last_publish = time.monotonic()
                continue
            try:
                cmd = self._commands.get(timeout=0.05)
            except queue.Empty:
                now = time.monotonic()
                self.flush_truth()  # no command within 50 ms: nothing buffered waits on one
                timeout = self.node_cfg.command_timeout_s
                if self.status == mav.TANDEM_SIM_STATUS_RUNNING and now - waited_since > timeout:
                    self.status = mav.TANDEM_SIM_STATUS_PAUSED
                    self.statustext(
                        mav.MAV_SEVERITY_ERROR,
                        f"sim: no command for tick {self.tick} in {timeout:.1f}s: paused",
                    )
                if now - last_publish > IDLE_REPUBLISH_S:
                    self.publish_state()
                    last_publish = now
                continue
            if cmd is PARK:
                continue
            if cmd is FC_CHANGED:  # e.g. armed: the state to answer goes out again at once
                if self.status != mav.TANDEM_SIM_STATUS_RUNNING:
                    self.publish_state()
                    last_publish = time.monotonic()
                continue
            if cmd.time_usec != round(self.plant.time_s * 1e6):
                self.stale_commands += 1  # not the answer to the state published
                continue
            omega = self._accepted(cmd)
            if omega is None:
                continue
            if self.status == mav.TANDEM_SIM_STATUS_PAUSED:
                self.statustext(mav.MAV_SEVERITY_NOTICE, f"sim: commands back at tick {self.tick}")
                pacers[True].reanchor()  # pace from here: no catching up for the pause
                pacers[False].reanchor()
            self.status = mav.TANDEM_SIM_STATUS_RUNNING
            mission = self._mission
            self._apply_pace_cap(pacers)
            pacer = pacers[mission]
            if pacer is not pacers[not mission]:
                pacers[not mission].reanchor()  # the other pace restarts from now when used
            pacer.step_started(time.monotonic(), self.plant.time_s)
            samples = self._integrate(omega, period)
            self.tick += 1
            self._wait_for_pace(pacer, mission)
            self.publish_sensors()  # (with sensors) the step's frames, then the tick and state
            self.publish_state()
            if samples is not None and len(samples.time_s):
                self._truth_buffer.add(samples)
                self.flush_truth(full_only=mission)  # outside a mission: every tick's at once
            waited_since = last_publish = time.monotonic()
        self.flush_truth()

    def _apply_pace_cap(self, pacers: dict[bool, LockstepPacer]) -> None:
        """A client's pace cap (MAV_CMD_TANDEM_SET_PACE) on both pacers; a change is logged."""
        cap = self._pace_cap.pace(time.monotonic())
        if cap == pacers[True].cap:
            return
        for p in pacers.values():
            p.set_cap(cap)
        if cap > 0:
            LOG.info("sim: lockstep paced at most %gx the wall clock (a MAVLink client)", cap)
        else:
            LOG.info("sim: lockstep pace cap lifted")

    def _wait_for_pace(self, pacer: LockstepPacer, mission: bool) -> None:
        """Lockstep: hold the step's state until ``pacer`` lets it out, heartbeats going on
        meanwhile; cut short when the fc's mission flag changes (a mission starting from an
        idle-paced hold goes on at the mission's pace at once), at a RESET / LOAD_CASE (it
        parks at once) or at stop."""
        beat_s = 1.0 / self.node_cfg.heartbeat_rate_hz
        while not self._stop.is_set() and self._mission == mission and not self._reset.is_set():
            delay = pacer.delay_s(time.monotonic(), self.plant.time_s)
            if delay <= 0:
                return
            self._pace_changed.clear()
            if self._mission == mission:  # (a change just before the clear is not lost)
                self._pace_changed.wait(min(delay, beat_s))
            self._heartbeat_due()

    def _run_realtime(self) -> None:
        self.statustext(mav.MAV_SEVERITY_INFO, f"sim: {request_realtime()}")
        self._run_realtime_loop()

    def _run_realtime_loop(self) -> None:
        """Wall-clock pacing in slices of REALTIME_SLICE_S. A command takes effect at its
        ``time_usec`` (sim time; held until then), or at once if that time has passed (counted
        as late); the first armed command starts the physics at once. The state goes out
        every ``1 / state_rate_hz``."""
        next_wall = time.monotonic()
        last_command_wall = None
        warned = False
        slice_index = 0
        pending = PendingCommands()
        while not self._stop.is_set():
            self._heartbeat_due()
            if self._park_if_asked():
                pending, last_command_wall, warned = PendingCommands(), None, False
            # (the case's sim.toml: a LOAD_CASE may change them)
            slices_per_state = max(1, round(1.0 / (self.node_cfg.state_rate_hz * REALTIME_SLICE_S)))
            slices_per_truth = max(1, round(self._truth_period_s / REALTIME_SLICE_S))
            now_us = round(self.plant.state().time_s * 1e6)
            while True:
                try:
                    cmd = self._commands.get_nowait()
                except queue.Empty:
                    break
                omega = self._accepted(cmd)
                if omega is None:
                    continue
                last_command_wall = time.monotonic()
                pending.add(
                    cmd.time_usec, omega, now_us, self.status == mav.TANDEM_SIM_STATUS_WAITING
                )
                if warned:
                    self.statustext(mav.MAV_SEVERITY_NOTICE, "sim: commands back")
                    warned = False
            for apply_us, omega, late in pending.due(now_us):
                if late and late_report_due(pending.late):
                    self.statustext(
                        mav.MAV_SEVERITY_WARNING,
                        f"sim: command for t={apply_us * 1e-6:.2f}s came "
                        f"{(now_us - apply_us) * 1e-3:.0f} ms late "
                        f"({pending.late} late so far)",
                    )
                self.plant.set_rotor_speeds(omega)
                self.status = mav.TANDEM_SIM_STATUS_RUNNING
            self.late_commands = pending.late
            if self.status == mav.TANDEM_SIM_STATUS_RUNNING:
                quiet = last_command_wall and (
                    time.monotonic() - last_command_wall > self.node_cfg.esc_timeout_s
                )
                if quiet and not warned:  # as real ESCs: a lost command stream stops them
                    self.plant.set_rotor_speeds(np.zeros(len(self.plant.state().rotor_speed)))
                    self.statustext(
                        mav.MAV_SEVERITY_CRITICAL,
                        f"sim: ESC timeout: no rotor command for {self.node_cfg.esc_timeout_s:.1f}"
                        "s (flight controller lost): rotors stopped",
                    )
                    warned = True
                self._integrate(None, REALTIME_SLICE_S)
                self.publish_sensors()  # (with sensors) at once: the slice's sim time is now
                self._sample_realtime(slices_per_truth)
            slice_index += 1
            if slice_index % slices_per_state == 0:
                if self.status == mav.TANDEM_SIM_STATUS_RUNNING:
                    self.tick += 1
                self.publish_state()
            next_wall += REALTIME_SLICE_S
            delay = next_wall - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_wall = time.monotonic()
