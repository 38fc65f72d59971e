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

The exchange is addressed (:mod:`messages.keys`): the states (flying on sensors: the sensor
frames) go to the fc alone, and the fc's HIL_ACTUATOR_CONTROLS to the simulator alone, read
in lockstep on the loop's own thread (:class:`messages.inbox.NodeInbox`). Every other node
gets the same frames on their public keys as telemetry copies (:mod:`messages.copies`), sent
at each control tick and before the loop waits.

Lockstep: the state of step k is published, and the next actuator period (timing.toml
``actuator_rate_hz``: 10 ms by default, the fc's inner loop; a whole control period with the
paper's held commands) is integrated only once the command answering step k arrives. A missing command is reported
(STATUSTEXT + log) and the sim pauses, re-publishing the paused state so a restarted
controller can pick it up; it never invents thrust. Physics starts with the first armed
command; until then the vehicle hangs at trim (status WAITING).

The shell holds the transport, the threads and the wall clock: its loops turn what it hears
into calls of pure parts and send the effects they return. One flight's state and frames are
:class:`sim.case.SimCase`; the lockstep loop's decisions :class:`sim.lockstep.LockstepGate`,
the real-time loop's :class:`sim.realtime.RealtimeGate`; which commands count is
:mod:`sim.commands`, how sim time follows wall time :mod:`sim.pacing`.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from common.process_exit import stall_dump
from common.realtime import request_realtime
from common.timing import TimingConfig
from common.vehicle import VehicleParams
from messages import keys
from messages.bus import Bus
from messages.copies import TelemetryCopies
from messages.dialect import mavlink as mav
from messages.drops import DROPS_PERIOD_S, drops_messages
from messages.inbox import NodeInbox
from messages.sensors import SENSOR_MESSAGES
from messages.statustext import StatustextIds
from sim.case import REALTIME_SLICE_S, Effect, SimCase, Text, command_ack, park, us
from sim.commands import (
    LoadCaseRequest,
    MessageRequest,
    PaceRequest,
    ResetRequest,
    decode_sim_command,
)
from sim.config import NodeConfig
from sim.lockstep import COMMAND_POLL_S, LockstepGate, Wake
from sim.pacing import LockstepPacer, PaceCap
from sim.plant import Plant
from sim.realtime import RealtimeGate

LOG = logging.getLogger("tandem.sim")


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
        stall_dumps: bool = False,
    ):
        """``stall_dumps``: a loop silent for :data:`common.process_exit.STALL_DUMP_S` writes
        every thread's stack to stderr (the process's node; not in a test's process)."""
        self.stall_dumps = stall_dumps
        self.vehicle = vehicle
        self.timing = timing
        self.bus = bus
        self.config_dir = config_dir  # where MAV_CMD_TANDEM_LOAD_CASE re-reads sim.toml
        self._stop = threading.Event()
        self._last_heartbeat = 0.0
        self._text_ids = StatustextIds()
        self.case = SimCase(plant, node_cfg, timing)
        self._commands = NodeInbox.addressed(  # the fc's HIL_ACTUATOR_CONTROLS and Wake items
            bus, ["HIL_ACTUATOR_CONTROLS"], keys.FLIGHT_CONTROLLER, timing.mode == "lockstep"
        )
        # what the fc reads, addressed to it; the state is telemetry (copies) in any case
        self._to_fc = set(SENSOR_MESSAGES) if timing.sensors != "truth" else {"TANDEM_SIM_STATE"}
        self._copies = TelemetryCopies(bus, keys.FLIGHT_CONTROLLER)
        self._reset = threading.Event()  # RESET / LOAD_CASE: park at the loop's next turn
        self._reset_request: ResetRequest | LoadCaseRequest | None = None
        self._mission = False  # the fc flies a mission (lockstep: mission pace, else idle pace)
        self._fc_announced: tuple[int, bool] | None = None  # (custom_mode, armed) last heard
        self._pace_changed = threading.Event()  # the mission flag changed, or stop: pace anew
        self._pace_cap = PaceCap()  # MAV_CMD_TANDEM_SET_PACE (tandem-mavlink's clients)
        self._last_drops = 0.0
        bus.subscribe(["COMMAND_LONG"], self._on_command_long)
        bus.subscribe(["HEARTBEAT"], self._on_fc_heartbeat, keys.FLIGHT_CONTROLLER)

    @property
    def plant(self) -> Plant:
        return self.case.plant

    # ------------------------------------------------------------------ inbound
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
                self._commands.put(Wake.PARK)
        elif isinstance(request, PaceRequest):
            error = request.error()
            if error is None:
                self._pace_cap.set(request.pace, request.lease_s, time.monotonic())
            else:
                LOG.warning("sim: MAV_CMD_TANDEM_SET_PACE refused: %s", error)
            self._ack(
                msg.command,
                mav.MAV_RESULT_ACCEPTED if error is None else mav.MAV_RESULT_DENIED,
                request.sender,
            )
        elif isinstance(request, MessageRequest):
            heartbeat = request.message_id == mav.MAVLINK_MSG_ID_HEARTBEAT
            wanted = heartbeat or request.message_id == mav.MAVLINK_MSG_ID_TANDEM_PLANT
            self._ack(
                msg.command,
                mav.MAV_RESULT_ACCEPTED if wanted else mav.MAV_RESULT_UNSUPPORTED,
                request.sender,
            )
            if heartbeat:  # a ground station's status: drop counters, then the heartbeat
                self._last_drops = self._last_heartbeat = float("-inf")
            elif wanted:
                self.bus.publish(self.case.plant_frame())

    def _on_fc_heartbeat(self, msg, key) -> None:
        """Bus thread: a bool the loop only reads (its pace while no mission runs). The fc's
        HEARTBEAT names its mode (custom_mode) and arming and goes out at once when either
        changes: one frame per change, not the controller status of every tick. A change
        wakes the lockstep loop (:attr:`Wake.FC_CHANGED`, :attr:`_pace_changed`), so a flight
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
            self._commands.put(Wake.FC_CHANGED)

    def _park_if_asked(self) -> bool:
        """A RESET / LOAD_CASE heard: parked (:func:`sim.case.park`), the commands sent
        before it dropped; True when it parked."""
        if not self._reset.is_set():
            return False
        self._reset.clear()
        request = self._reset_request
        assert request is not None
        self.case, effects = park(self.case, request, self._load_case)
        self._commands.clear()
        self._fc_announced = None  # the fc's next HEARTBEAT re-sends the parked state at once
        self._emit(effects)
        self._copies.flush()
        return True

    def _load_case(self) -> SimCase:
        """MAV_CMD_TANDEM_LOAD_CASE: the case of :attr:`config_dir`'s sim.toml, read again."""
        return SimCase.load(self.vehicle, self.timing, self.config_dir)

    # ----------------------------------------------------------------- outbound
    def _emit(self, effects: list[Effect]) -> None:
        """Send effects in order: a message, a batch (one put), a STATUSTEXT (logged); the
        exchange's frames to the fc and held as telemetry copies."""
        for effect in effects:
            if isinstance(effect, Text):
                self.statustext(effect.severity, effect.text)
                continue
            msgs = effect if isinstance(effect, list) else [effect]
            name = msgs[0].get_type()
            if name in self._to_fc:
                self._copies.send(msgs)
            elif name == "TANDEM_SIM_STATE":  # flying on sensors: telemetry alone
                self._copies.hold(msgs)
            else:
                self.bus.publish_batch(msgs)

    def _ack(self, command: int, result: int, to: tuple[int, int]) -> None:
        self.bus.publish(command_ack(command, result, to))

    def statustext(self, severity: int, text: str) -> None:
        LOG.warning(text) if severity <= mav.MAV_SEVERITY_WARNING else LOG.info(text)
        for msg in self._text_ids.messages(severity, text):
            self.bus.publish(msg)

    def _heartbeat_due(self) -> None:
        now = time.monotonic()
        if now - self._last_drops >= DROPS_PERIOD_S:
            self._last_drops = now
            for msg in drops_messages(self.bus.drops):
                self.bus.publish(msg)
        if now - self._last_heartbeat >= 1.0 / self.case.node_cfg.heartbeat_rate_hz:
            self._last_heartbeat = now
            self.bus.publish(self.case.heartbeat())
            if self.stall_dumps:
                stall_dump()  # (a loop that stops turning writes where it is to the log)

    # ------------------------------------------------------------------ loops
    def stop(self) -> None:
        self._stop.set()
        self._pace_changed.set()
        if self.stall_dumps:
            stall_dump(armed=False)  # (closing the bus is no stall)

    def run(self) -> None:
        self.case.compile_kernels()  # before the first state: the first slice must not stall
        self.bus.publish(self.case.plant_frame())
        try:
            if self.timing.mode == "lockstep":
                self._run_lockstep()
            else:
                self.statustext(mav.MAV_SEVERITY_INFO, f"sim: {request_realtime()}")
                self._run_realtime()
        finally:
            self._commands.close()

    def _run_lockstep(self) -> None:
        """Each command answering the published state steps one actuator period; the step's
        state waits for its pace (:class:`sim.lockstep.LockstepGate`)."""
        self._emit(self.case.state_frames())
        gate = LockstepGate(self.timing, time.monotonic())
        while not self._stop.is_set():
            self._heartbeat_due()
            if self._park_if_asked():
                gate.published(time.monotonic())
                continue
            try:
                item = self._commands.get(timeout=COMMAND_POLL_S)
            except queue.Empty:
                self._idle_turn(gate)
                continue
            if item is Wake.FC_CHANGED:
                self._emit(gate.fc_changed(self.case, time.monotonic()))
            if isinstance(item, Wake):
                self._copies.flush()
                continue
            omega, effects = gate.command(self.case, item, self.vehicle.rotor_speed_max)
            self._emit(effects)
            if omega is None:  # a command that steps nothing is no command: as a wait's end
                self._idle_turn(gate)
                continue
            mission = self._mission
            cap_change = gate.set_cap(self._pace_cap.pace(time.monotonic()))
            if cap_change is not None:
                LOG.info(cap_change)
            pacer, samples, effects = gate.step(self.case, omega, mission, time.monotonic())
            self._emit(effects)
            self._wait_for_pace(pacer, mission)
            self._emit(gate.frames(self.case, samples, mission))
            if self.case.tick % self.timing.actuator_steps == 0:
                self._copies.flush()  # a control tick's copies in one batch per name
            gate.published(time.monotonic())
        self._emit(self.case.flush_truth())
        self._copies.flush()

    def _idle_turn(self, gate: LockstepGate) -> None:
        """A lockstep wait that ended with nothing to step: the pause after
        ``command_timeout_s`` and the state's re-publication (:meth:`LockstepGate.idle`), then
        the copies held."""
        self._emit(gate.idle(self.case, time.monotonic()))
        self._copies.flush()

    def _wait_for_pace(self, pacer: LockstepPacer, mission: bool) -> None:
        """Lockstep: hold the step's state until ``pacer`` lets it out, heartbeats going on
        meanwhile; cut short when the fc's mission flag changes (a mission starting from an
        idle-paced hold goes on at the mission's pace at once), at a RESET / LOAD_CASE (it
        parks at once) or at stop."""
        beat_s = 1.0 / self.case.node_cfg.heartbeat_rate_hz
        while not self._stop.is_set() and self._mission == mission and not self._reset.is_set():
            delay = pacer.delay_s(time.monotonic(), self.case.plant.time_s)
            if delay <= 0:
                return
            self._copies.flush()  # paced: the copies go out before the loop sleeps
            self._pace_changed.clear()
            if self._mission == mission:  # (a change just before the clear is not lost)
                self._pace_changed.wait(min(delay, beat_s))
            self._heartbeat_due()

    def _run_realtime(self) -> None:
        """Wall-clock pacing in slices of REALTIME_SLICE_S (:class:`sim.realtime.RealtimeGate`):
        the commands heard take effect at their time, a running flight integrates, the state
        goes out at its rate."""
        next_wall = time.monotonic()
        gate = RealtimeGate()
        while not self._stop.is_set():
            self._heartbeat_due()
            if self._park_if_asked():
                gate.parked()
            case = self.case  # (a LOAD_CASE's)
            now_us = us(case.plant.state().time_s)
            while True:
                try:
                    cmd = self._commands.get_nowait()
                except queue.Empty:
                    break
                rotor_max = self.vehicle.rotor_speed_max
                self._emit(gate.command(case, cmd, rotor_max, now_us, time.monotonic()))
            self._emit(gate.apply_due(case, now_us))
            self._emit(gate.run_slice(case, time.monotonic()))
            self._emit(gate.end_slice(case))
            self._copies.flush()  # real time: every slice's copies at once
            next_wall += REALTIME_SLICE_S
            delay = next_wall - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_wall = time.monotonic()
