"""tandem-sim's loop decisions without a bus or a clock: a SimCase (a real plant) driven by
the lockstep and real-time gates with made-up wall times; their effects are checked in order.
The loops around them (threads, waits) are the shell's, tested in test_sim_sensors (in
process) and the stack tests (real processes)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.timing import TimingConfig
from common.vehicle import load_vehicle
from messages.dialect import mavlink as mav
from sim.case import REALTIME_SLICE_S, SimCase, Text
from sim.config import load_sim_config
from sim.lockstep import IDLE_REPUBLISH_S, LockstepGate
from sim.plant import Plant
from sim.realtime import RealtimeGate

CONFIG = load_sim_config()
VEHICLE = load_vehicle()
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
W_MAX = VEHICLE.rotor_speed_max


def case_of(**timing) -> SimCase:
    return SimCase(Plant(VEHICLE, CONFIG), CONFIG.node, TimingConfig(**timing))


def trim_command(case: SimCase, time_usec: int, mode: int = ARMED):
    controls = (case.plant.trim_rotor_speeds / W_MAX).tolist() + [0.0] * 8
    return mav.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, 1)


def kinds(effects) -> list[str]:
    return [
        "TEXT" if isinstance(e, Text) else "BATCH" if isinstance(e, list) else e.get_type()
        for e in effects
    ]


def texts(effects) -> list[str]:
    return [e.text for e in effects if isinstance(e, Text)]


def test_a_truth_rate_off_the_control_period_is_refused():
    node = dataclasses.replace(CONFIG.node, truth_rate_hz=52.0)
    with pytest.raises(ValueError, match="truth_rate_hz = 52.0 Hz must divide"):
        SimCase(Plant(VEHICLE, CONFIG), node, TimingConfig())


def test_lockstep_steps_only_on_the_answer_to_the_published_state():
    case = case_of(sensors="truth")
    gate = LockstepGate(TimingConfig(sensors="truth"), now_s=0.0)
    assert kinds(case.state_frames()) == ["TANDEM_SIM_STATE"]
    assert gate.command(case, trim_command(case, 10_000), W_MAX) == (None, [])  # stale
    assert case.stale_commands == 1 and case.status == mav.TANDEM_SIM_STATUS_WAITING
    omega, effects = gate.command(case, trim_command(case, 0, mode=0), W_MAX)
    assert omega is None and effects == []  # disarmed before the physics: ignored, not counted
    omega, effects = gate.command(case, trim_command(case, 0), W_MAX)
    assert omega is not None and effects == [] and case.status == mav.TANDEM_SIM_STATUS_RUNNING
    pacer, samples, effects = gate.step(case, omega, mission=True, now_s=0.0)
    assert effects == [] and case.tick == 1 and case.time_us == 10_000
    assert samples is not None and len(samples.time_s) == 0  # 50 Hz: none in the first 10 ms
    assert pacer is gate.pacers[True] and pacer.delay_s(0.0, case.plant.time_s) == 0.0
    frames = gate.frames(case, samples, mission=True)
    assert kinds(frames) == ["TANDEM_SIM_STATE"]
    assert (frames[0].tick, frames[0].time_usec) == (1, 10_000)
    # a non-finite command is rejected, counted and reported; the flight waits for another
    bad = trim_command(case, 10_000)
    bad.controls[0] = float("nan")
    omega, effects = gate.command(case, bad, W_MAX)
    assert omega is None and case.rejected_commands == 1
    assert texts(effects) == ["sim: rejected non-finite/out-of-range command"]


def test_a_missing_command_pauses_and_its_return_resumes_at_the_same_tick():
    case = case_of(sensors="truth")
    gate = LockstepGate(TimingConfig(sensors="truth"), now_s=100.0)
    omega, _ = gate.command(case, trim_command(case, 0), W_MAX)
    assert omega is not None
    gate.step(case, omega, mission=True, now_s=100.0)
    gate.published(100.0)
    timeout = CONFIG.node.command_timeout_s
    assert gate.idle(case, 100.0 + IDLE_REPUBLISH_S / 2) == []  # nothing due yet
    republished = gate.idle(case, 100.0 + IDLE_REPUBLISH_S * 1.5)
    assert kinds(republished) == ["TANDEM_SIM_STATE"]  # the state again, still running
    assert case.status == mav.TANDEM_SIM_STATUS_RUNNING
    effects = gate.idle(case, 100.0 + timeout + 0.01)
    assert texts(effects) == [f"sim: no command for tick 1 in {timeout:.1f}s: paused"]
    assert kinds(effects) == ["TEXT", "TANDEM_SIM_STATE"]
    assert effects[1].sim_status == mav.TANDEM_SIM_STATUS_PAUSED
    assert gate.fc_changed(case, 200.0)[0].get_type() == "TANDEM_SIM_STATE"  # paused: again
    gate.pacers[True].step_started(0.0, 0.0)  # an anchor from before the pause ...
    omega, effects = gate.command(case, trim_command(case, 10_000), W_MAX)
    assert omega is not None and texts(effects) == ["sim: commands back at tick 1"]
    assert case.status == mav.TANDEM_SIM_STATUS_RUNNING
    assert gate.pacers[True]._anchor is None  # ... forgotten: no catching up for the pause
    assert gate.fc_changed(case, 201.0) == []  # running: its next state is on its way


def test_the_pace_cap_reaches_both_pacers_and_is_named_once():
    gate = LockstepGate(TimingConfig(speed_factor=5.0, idle_speed_factor=0.0), now_s=0.0)
    assert gate.set_cap(2.0) == "sim: lockstep paced at most 2x the wall clock (a MAVLink client)"
    assert gate.set_cap(2.0) is None
    assert gate.pacers[True].factor == 2.0 and gate.pacers[False].factor == 2.0
    assert gate.set_cap(0.0) == "sim: lockstep pace cap lifted"
    assert gate.pacers[True].factor == 5.0 and gate.pacers[False].factor == 0.0


def test_a_lockstep_mission_sends_its_truth_in_whole_frames_and_all_outside_one():
    case = case_of(sensors="truth")
    gate = LockstepGate(TimingConfig(sensors="truth"), now_s=0.0)
    frames: list = []
    for _ in range(20):  # 0.2 s: 10 truth samples (50 Hz)
        omega, _ = gate.command(case, trim_command(case, case.time_us), W_MAX)
        assert omega is not None
        _, samples, _ = gate.step(case, omega, mission=True, now_s=0.0)
        frames += gate.frames(case, samples, mission=True)
    truth = [f for f in frames if f.get_type() == "TANDEM_TRUTH_SAMPLES"]
    assert [t.count for t in truth] == [8]  # one whole frame; 2 samples wait
    assert [t.count for t in case.flush_truth()] == [2]


def test_a_divergence_sends_the_truth_then_its_report_and_ignores_later_commands():
    case = case_of(sensors="truth")
    gate = LockstepGate(TimingConfig(sensors="truth"), now_s=0.0)
    effects: list = []  # armed, rotors off: free fall out of the geofence
    while case.status != mav.TANDEM_SIM_STATUS_DIVERGED:
        omega, _ = gate.command(case, trim_command(case, case.time_us, ARMED), W_MAX)
        assert omega is not None
        _, samples, step_effects = gate.step(case, omega * 0.0, mission=True, now_s=0.0)
        effects += step_effects
        effects += gate.frames(case, samples, mission=True)
        assert case.tick < 1000
    report = [i for i, e in enumerate(effects) if isinstance(e, Text)]
    assert len(report) == 1 and texts(effects)[0].startswith("DIVERGED t=")
    assert "TANDEM_TRUTH_SAMPLES" not in kinds(effects[report[0] :])  # all the truth first
    assert case.flush_truth() == []
    assert gate.command(case, trim_command(case, case.time_us), W_MAX) == (None, [])


def test_realtime_holds_a_command_until_its_time_and_counts_it_late_after():
    case = case_of(mode="realtime", sensors="truth")
    gate = RealtimeGate()
    # parked: an armed command answering a state from before the park (sent by a fc that had
    # not heard of the reset yet) is counted and never starts the physics
    assert gate.command(case, trim_command(case, 2_740_000), W_MAX, now_us=0, wall_s=1.0) == []
    assert gate.apply_due(case, 0) == [] and case.status == mav.TANDEM_SIM_STATUS_WAITING
    assert case.stale_commands == 1
    first = gate.command(case, trim_command(case, 0), W_MAX, now_us=0, wall_s=1.0)
    assert first == []  # the first armed one answering the parked state applies now
    assert gate.apply_due(case, 0) == [] and case.status == mav.TANDEM_SIM_STATUS_RUNNING
    gate.command(case, trim_command(case, 20_000), W_MAX, now_us=0, wall_s=1.0)
    assert gate.apply_due(case, 15_000) == [] and gate.pending.late == 0  # held
    late = gate.apply_due(case, 25_000)
    assert texts(late) == ["sim: command for t=0.02s came 5 ms late (1 late so far)"]
    assert case.late_commands == 1


def test_realtime_slices_publish_the_state_at_its_rate_and_the_escs_time_out():
    case = case_of(mode="realtime", sensors="truth")
    gate = RealtimeGate()
    gate.command(case, trim_command(case, 0), W_MAX, now_us=0, wall_s=10.0)
    gate.apply_due(case, 0)
    per_state = round(1.0 / (CONFIG.node.state_rate_hz * REALTIME_SLICE_S))
    states = []
    for _ in range(per_state * 3):
        assert gate.run_slice(case, wall_s=10.0) == []
        states += gate.end_slice(case)
    assert [s.tick for s in states] == [1, 2, 3]
    assert case.time_us == round(per_state * 3 * REALTIME_SLICE_S * 1e6)
    quiet = 10.0 + CONFIG.node.esc_timeout_s + 0.01
    effects = gate.run_slice(case, wall_s=quiet)
    assert texts(effects)[0].startswith("sim: ESC timeout: no rotor command for ")
    assert np.all(case.plant.state().rotor_speed < case.plant.trim_rotor_speeds)  # lag: falling
    assert texts(gate.run_slice(case, wall_s=quiet + 1.0)) == []  # reported once
    back = gate.command(case, trim_command(case, 0), W_MAX, now_us=case.time_us, wall_s=quiet)
    assert texts(back) == ["sim: commands back"]


def test_a_realtime_divergence_on_sensors_sends_no_empty_batch():
    """Real time on sensors: a slice that diverges at its first physics step, before its
    first IMU sample (5 ms into the flight; the 250 Hz IMU's next is at 8 ms), has no IMU
    batch, not an empty one (the sim's shell crashed on it: IndexError in _emit, the compose
    stack's sim after its flight diverged)."""
    case = case_of(mode="realtime", sensors="simulated")
    gate = RealtimeGate()
    gate.command(case, trim_command(case, 0), W_MAX, now_us=0, wall_s=10.0)
    gate.apply_due(case, 0)
    first = gate.run_slice(case, wall_s=10.0) + gate.end_slice(case)
    assert "HIGHRES_IMU" in [m.get_type() for e in first if isinstance(e, list) for m in e]
    s = case.plant.state()
    up = np.array([0.0, 0.0, 100.0])  # everything far above the geofence
    case.plant.set_state(
        dataclasses.replace(s, quad_pos=s.quad_pos + up, payload_pos=s.payload_pos + up)
    )
    effects = gate.run_slice(case, wall_s=10.0)
    assert case.status == mav.TANDEM_SIM_STATUS_DIVERGED
    assert any(t.startswith("DIVERGED t=0.00") for t in texts(effects))
    assert all(e for e in effects if isinstance(e, list))  # every batch holds a frame


def test_a_reset_parks_the_case_as_at_a_fresh_start():
    case = case_of(sensors="simulated")
    gate = LockstepGate(TimingConfig(sensors="simulated"), now_s=0.0)
    before = kinds(case.state_frames())
    assert before == ["TANDEM_MOCAP", "TANDEM_SENSOR_TICK", "TANDEM_SIM_STATE"]  # parked pose
    omega, _ = gate.command(case, trim_command(case, 0), W_MAX)
    assert omega is not None
    _, samples, _ = gate.step(case, omega, mission=False, now_s=0.0)
    step = kinds(gate.frames(case, samples, mission=False))
    assert step == ["BATCH", "TANDEM_SENSOR_TICK", "TANDEM_SIM_STATE"]  # 8 IMU frames: one put
    case.reset()
    assert (case.tick, case.time_us, case.status) == (0, 0, mav.TANDEM_SIM_STATUS_WAITING)
    parked = case.state_frames()
    assert kinds(parked) == before and parked[1].imu_count == 0


def test_a_reset_and_a_load_case_park_and_ack_after_the_parked_state():
    from common.config import ConfigError
    from sim.case import park
    from sim.commands import LoadCaseRequest, ResetRequest

    case = case_of(sensors="truth")
    gate = LockstepGate(TimingConfig(sensors="truth"), now_s=0.0)
    omega, _ = gate.command(case, trim_command(case, 0), W_MAX)
    assert omega is not None
    gate.step(case, omega, mission=True, now_s=0.0)
    fresh = case_of(sensors="truth")

    def refused() -> SimCase:
        raise ConfigError("sim.toml: plant.payload_mass: must be > 0")

    same, effects = park(case, ResetRequest((255, 190)), lambda: fresh)
    assert same is case and (case.tick, case.time_us) == (0, 0)
    assert kinds(effects) == ["TEXT", "TANDEM_SIM_STATE", "COMMAND_ACK"]
    ack = effects[-1]
    assert (ack.command, ack.result) == (mav.MAV_CMD_TANDEM_RESET, mav.MAV_RESULT_ACCEPTED)
    assert (ack.target_system, ack.target_component) == (255, 190)
    loaded, effects = park(case, LoadCaseRequest((255, 190)), lambda: fresh)
    assert loaded is fresh
    assert kinds(effects) == ["TANDEM_PLANT", "TEXT", "TANDEM_SIM_STATE", "COMMAND_ACK"]
    assert effects[-1].result == mav.MAV_RESULT_ACCEPTED
    kept, effects = park(case, LoadCaseRequest((255, 190)), refused)
    assert kept is case and texts(effects) == [
        "sim: case not loaded: sim.toml: plant.payload_mass: must be > 0"
    ]
    assert effects[0].severity == mav.MAV_SEVERITY_ERROR
    assert effects[-1].result == mav.MAV_RESULT_FAILED
