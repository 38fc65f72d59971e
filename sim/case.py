"""One flight of the simulator: the plant, its sensor models, the tick, the status and the
frames not yet published. Pure: every method returns its effects (:data:`Effect`) for the
shell to send, in order; nothing here touches the bus or the clock.

An effect is a MAVLink message (one put), a list of them (one batched put:
``Bus.publish_batch``) or a :class:`Text` (a STATUSTEXT, logged, its id from the shell).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.config import ConfigError
from common.timing import TimingConfig
from common.vehicle import VehicleParams
from messages.dialect import mavlink as mav
from messages.sensors import SensorTick, encode_imus, encode_mocap, encode_sensor_tick
from messages.state import encode_bodies
from sim.commands import LoadCaseRequest, ResetRequest, accept_command
from sim.config import NodeConfig, load_sim_config
from sim.plant import Plant, StateSamples, TruthSamples
from sim.sensors import SensorSuite
from sim.truth import TruthBuffer, plant_message, truth_messages

REALTIME_SLICE_S = 0.005  # real time: integration slice; commands take effect between slices
SYSTEM_STATUS = {  # the simulator's status as a HEARTBEAT's MAV_STATE
    mav.TANDEM_SIM_STATUS_WAITING: mav.MAV_STATE_STANDBY,
    mav.TANDEM_SIM_STATUS_RUNNING: mav.MAV_STATE_ACTIVE,
    mav.TANDEM_SIM_STATUS_PAUSED: mav.MAV_STATE_CRITICAL,
    mav.TANDEM_SIM_STATUS_DIVERGED: mav.MAV_STATE_EMERGENCY,
}


@dataclass(frozen=True)
class Text:
    """A STATUSTEXT to send (and log): MAV_SEVERITY ``severity``, ``text``."""

    severity: int
    text: str


Effect = Any  # a MAVLink message, a list of them (one put) or a Text


def us(time_s: float) -> int:
    """Sim time ``time_s`` (s) in whole us, as every frame carries it."""
    return round(time_s * 1e6)


class SimCase:
    """Everything a flight changes, as at a fresh start: ``plant`` (at its initial pose, its
    seeds), its sensor models (timing.toml ``sensors = "simulated"``), the tick, the status,
    the counted commands and the truth not yet published. ValueError (for a truth rate that
    does not divide the control period, or sensor rates that do not fit timing.toml)."""

    def __init__(self, plant: Plant, node_cfg: NodeConfig, timing: TimingConfig):
        truth_period_s = 1.0 / node_cfg.truth_rate_hz
        per_tick = timing.control_period_s / truth_period_s
        if abs(per_tick - round(per_tick)) > 1e-9:
            raise ValueError(
                f"sim.toml node.truth_rate_hz = {node_cfg.truth_rate_hz} Hz must divide the "
                f"control period ({timing.control_period_s} s) into whole samples"
            )
        self.sensors: SensorSuite | None = None
        if timing.sensors == "simulated":
            plant.config.sensors.check_timing(timing)
            self.sensors = SensorSuite(plant.config.sensors, plant.params.gravity)
        self.plant, self.node_cfg, self.truth_period_s = plant, node_cfg, truth_period_s
        self.lockstep = timing.mode == "lockstep"
        self._sensed: list[StateSamples] = []  # the plant on the IMU grid, not yet measured
        self._imu_since_tick = self._mocap_since_tick = 0  # frames counted for the next tick
        self._truth: list = []  # real time: PlantState samples not yet published
        self._truth_buffer = TruthBuffer()  # lockstep: samples not yet published
        self.tick = 0
        self.status = mav.TANDEM_SIM_STATUS_WAITING
        self.rejected_commands = 0
        self.stale_commands = 0  # commands that answer no published state (or, parked, an old one)
        self.late_commands = 0  # real time: commands that arrived after their time_usec

    @classmethod
    def load(cls, vehicle: VehicleParams, timing: TimingConfig, config_dir) -> SimCase:
        """The case of ``config_dir``'s sim.toml, kernels compiled (already in this process:
        fast). ConfigError or ValueError: nothing built."""
        sim_cfg = load_sim_config(config_dir)
        case = cls(Plant(vehicle, sim_cfg), sim_cfg.node, timing)
        case.compile_kernels()
        return case

    def compile_kernels(self) -> None:
        """Compile the plant's (and sensor models') kernels: before the first state."""
        self.plant.compile_kernels(recorded=self.sensors is not None)
        if self.sensors is not None:
            self.sensors.compile_kernels()

    def reset(self) -> None:
        """Back to the initial pose at rest, WAITING; seeds and biases as at a fresh start."""
        self.plant.reset()
        if self.sensors is not None:
            self.sensors.reset()
            self._sensed.clear()
            self._imu_since_tick = self._mocap_since_tick = 0
        self.status = mav.TANDEM_SIM_STATUS_WAITING
        self.tick = 0

    @property
    def time_us(self) -> int:
        return us(self.plant.time_s)

    def accept(self, msg, rotor_speed_max: float) -> tuple[np.ndarray | None, list[Effect]]:
        """Rotor speeds (8,) rad/s a HIL_ACTUATOR_CONTROLS asks for (controls x
        ``rotor_speed_max`` rad/s), or None when it is to be ignored: after divergence,
        disarmed or stale (answering a state from before a park) before the physics started
        (counted), or unusable (counted and reported)."""
        stamped_now = msg.time_usec == self.time_us
        verdict = accept_command(self.status, msg.controls, msg.mode, rotor_speed_max, stamped_now)
        self.stale_commands += verdict.stale
        if not verdict.rejected:
            return verdict.rotor_speed, []
        self.rejected_commands += 1
        return None, [
            Text(mav.MAV_SEVERITY_WARNING, "sim: rejected non-finite/out-of-range command")
        ]

    # ------------------------------------------------------------------ physics
    def integrate(
        self, omega: np.ndarray | None, duration_s: float
    ) -> tuple[TruthSamples | None, list[Effect]]:
        """Hold ``omega`` (None: keep the current rotor speeds) for ``duration_s`` (one
        actuator period in lockstep; one slice in real time, whose samples
        :meth:`realtime_truth` collects); a divergence ends the flight with a report.

        Lockstep: the period's truth samples are returned, for the caller to publish after
        the next state (the fc waits for the state, nobody waits for the truth: off the
        critical path); at a divergence they go out first with any buffered ones, before its
        report."""
        if omega is not None:
            self.plant.set_rotor_speeds(omega)
        samples, effects = None, []
        sensors = self.sensors
        if self.lockstep:
            if sensors is None:
                divergence, samples = self.plant.advance_sampled(duration_s, self.truth_period_s)
            else:  # the same physics and truth samples, and the states on the IMU grid
                divergence, sensed, samples = self.plant.advance_recorded(
                    duration_s, sensors.imu_rate_hz, self.truth_period_s
                )
                self._sensed.append(sensed)
            if divergence is not None and samples is not None:
                self._truth_buffer.add(samples)
                effects += self.flush_truth()
                samples = None
        elif sensors is None:
            divergence = self.plant.advance(duration_s)
        else:
            divergence, sensed, _ = self.plant.advance_recorded(duration_s, sensors.imu_rate_hz)
            self._sensed.append(sensed)
        if divergence is not None:
            self.status = mav.TANDEM_SIM_STATUS_DIVERGED
            effects.append(
                Text(
                    mav.MAV_SEVERITY_CRITICAL,
                    f"DIVERGED t={divergence.time_s:.3f}s: {divergence.reason}",
                )
            )
        return samples, effects

    # ----------------------------------------------------------------- frames
    def state_frames(self) -> list[Effect]:
        """TANDEM_SIM_STATE now; with sensors, a TANDEM_SENSOR_TICK right before it (while
        WAITING after one fresh motion-capture frame of the parked pose)."""
        state = self.plant.published_state()
        effects: list[Effect] = []
        if self.sensors is not None:
            if self.status == mav.TANDEM_SIM_STATUS_WAITING:
                effects += self._mocap([self.sensors.parked(self.plant.state())])
            tick = SensorTick(
                us(state.time_s), self.tick, self.status, self._imu_since_tick,
                self._mocap_since_tick,
            )  # fmt: skip
            effects.append(encode_sensor_tick(tick))
            self._imu_since_tick = self._mocap_since_tick = 0
        effects.append(encode_bodies(state, us(state.time_s), self.tick, self.status))
        return effects

    def sensor_frames(self) -> list[Effect]:
        """The sensor frames of the plant's samples since the last call: every HIGHRES_IMU
        (time order, quad 1 then quad 2; one put per step), then the TANDEM_MOCAP frames
        delivered by now (capture + latency <= sim time now); counted for the next tick."""
        if self.sensors is None:
            return []
        now_us = us(self.plant.time_s)
        effects: list[Effect] = []
        frames = []
        for sensed in self._sensed:
            imu, mocap = self.sensors.measure(sensed, now_us)
            if imu:  # (a step that diverged before the IMU's next sample has none)
                effects.append(encode_imus(imu))
            self._imu_since_tick += len(imu)
            frames += mocap
        self._sensed.clear()
        return effects + self._mocap(frames + self.sensors.due(now_us))

    def _mocap(self, frames) -> list[Effect]:
        self._mocap_since_tick += len(frames)
        return [encode_mocap(frame) for frame in frames]

    def plant_frame(self):
        """TANDEM_PLANT: what the simulator integrates."""
        return plant_message(self.plant, us(self.plant.state().time_s))

    def heartbeat(self):
        """HEARTBEAT: the simulator's status in custom_mode and as a MAV_STATE."""
        return mav.MAVLink_heartbeat_message(
            type=mav.MAV_TYPE_GENERIC,
            autopilot=mav.MAV_AUTOPILOT_INVALID,
            base_mode=0,
            custom_mode=self.status,
            system_status=SYSTEM_STATUS[self.status],
            mavlink_version=3,
        )

    # ------------------------------------------------------------------ truth
    def _truth_frames(self, samples: TruthSamples) -> list[Effect]:
        return list(truth_messages(samples, us(self.truth_period_s)))

    def add_truth(self, samples: TruthSamples | None, full_only: bool) -> list[Effect]:
        """Lockstep: a step's samples buffered, the whole frames (or all) due."""
        if samples is None or not len(samples.time_s):
            return []
        self._truth_buffer.add(samples)
        return self.flush_truth(full_only)

    def flush_truth(self, full_only: bool = False) -> list[Effect]:
        """Lockstep: the buffered truth samples (all, or whole frames only)."""
        samples = self._truth_buffer.take(full_only)
        return [] if samples is None else self._truth_frames(samples)

    def realtime_truth(self, slices_per_truth: int) -> list[Effect]:
        """Real time: keep the truth every ``slices_per_truth`` slices of sim time; frames
        every 8 samples, and for what is left when the physics stops (divergence)."""
        s = self.plant.state()
        diverged = self.plant.diverged is not None
        if round(s.time_s / REALTIME_SLICE_S) % slices_per_truth == 0 and not diverged:
            self._truth.append(s)
        if not (len(self._truth) >= 8 or (diverged and self._truth)):
            return []
        samples = TruthSamples(
            np.array([x.time_s for x in self._truth]),
            np.array([x.payload_pos for x in self._truth]),
            np.array([x.quad_pos for x in self._truth]),
        )
        self._truth.clear()
        return self._truth_frames(samples)


def command_ack(command: int, result: int, to: tuple[int, int]):
    """COMMAND_ACK of MAV_CMD ``command`` with MAV_RESULT ``result`` to (sysid, compid) ``to``."""
    return mav.MAVLink_command_ack_message(
        command=command, result=result, target_system=to[0], target_component=to[1]
    )


def park(
    case: SimCase, request: ResetRequest | LoadCaseRequest, load: Callable[[], SimCase]
) -> tuple[SimCase, list[Effect]]:
    """A RESET or LOAD_CASE: the case to go on with, parked at the initial pose at rest,
    WAITING (as before the first arm, diverged or not): after a LOAD_CASE the one ``load()``
    builds (sim.toml read again), or the old one when that raises ConfigError or ValueError.
    The effects in order: the old case's buffered truth, the new case's TANDEM_PLANT, the
    report, the parked state, then the ack (a state heard after it is the parked one)."""
    effects = case.flush_truth()
    result, text = mav.MAV_RESULT_ACCEPTED, "sim: reset: parked at the initial pose (WAITING)"
    command = mav.MAV_CMD_TANDEM_RESET
    if isinstance(request, LoadCaseRequest):
        command, text = mav.MAV_CMD_TANDEM_LOAD_CASE, "sim: case loaded: parked (WAITING)"
        try:
            case = load()
            effects.append(case.plant_frame())
        except (ConfigError, ValueError) as exc:
            result, text = mav.MAV_RESULT_FAILED, f"sim: case not loaded: {exc}"
    if command == mav.MAV_CMD_TANDEM_RESET or result != mav.MAV_RESULT_ACCEPTED:
        case.reset()
    accepted = result == mav.MAV_RESULT_ACCEPTED
    effects.append(Text(mav.MAV_SEVERITY_NOTICE if accepted else mav.MAV_SEVERITY_ERROR, text))
    return case, effects + case.state_frames() + [command_ack(command, result, request.sender)]
