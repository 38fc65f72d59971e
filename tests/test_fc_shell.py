"""tandem-fc's shell (flight/node.py) driven message by message on the in-memory bus, as
PX4 drives a module's Run() in its tests: which keys it subscribes to, and one sensor tick
through the estimator to a rotor command. The real-process flights are in test_sil_stack."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from common.vehicle import load_vehicle
from flight.run import build_flight_node
from messages import keys
from messages.dialect import mavlink as mav
from messages.memory_bus import MemoryNetwork
from messages.sensors import (
    ImuSample,
    MocapFrame,
    SensorTick,
    encode_imu,
    encode_mocap,
    encode_sensor_tick,
)
from sim.config import load_sim_config
from sim.plant import Plant
from tests.sil import set_sensors

ROOT = Path(__file__).resolve().parent.parent
TRUTH = {"TANDEM_SIM_STATE", "TANDEM_TRUTH_SAMPLES"}


def config_dir(tmp: Path, sensors: str) -> Path:
    cfg = tmp / "config"
    shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
    set_sensors(cfg, sensors)
    return cfg


@pytest.fixture(scope="module")
def sensor_stack(tmp_path_factory):
    """An fc flying on sensors, with the simulator's and a ground station's sessions."""
    net = MemoryNetwork()
    fc_bus = net.bus(*keys.FLIGHT_CONTROLLER)
    node = build_flight_node(config_dir(tmp_path_factory.mktemp("fc"), "simulated"), fc_bus)
    return net, node, net.bus(*keys.SIMULATOR), net.bus(*keys.GROUND_STATION)


def published(net: MemoryNetwork, name: str, start: int = 0, to=None) -> list:
    """Messages ``name`` published since ``start`` (addressed ``to`` one node: only those)."""
    end = None if to is None else keys.key(0, 0, name, to).split(name, 1)[1]
    return [
        m
        for k, m in net.published[start:]
        if m.get_type() == name and (end is None or k.endswith(end))
    ]


def test_on_sensors_the_fc_subscribes_to_no_truth(sensor_stack):
    net, node, _, _ = sensor_stack
    names = net.names_subscribed(keys.FLIGHT_CONTROLLER)
    assert names.isdisjoint(TRUTH) and "*" not in names
    assert {"HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"} <= names


def test_on_the_truth_the_fc_subscribes_to_the_state_and_no_sensor(tmp_path):
    net = MemoryNetwork()
    build_flight_node(config_dir(tmp_path, "truth"), net.bus(*keys.FLIGHT_CONTROLLER))
    names = net.names_subscribed(keys.FLIGHT_CONTROLLER)
    assert "TANDEM_SIM_STATE" in names
    assert names.isdisjoint({"HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK"})


def test_a_sensor_tick_becomes_an_estimate_and_a_rotor_command(sensor_stack, monkeypatch):
    """Parked (WAITING): a mocap frame and a tick start the estimator; arming is accepted
    only then; the next tick is answered with HIL_ACTUATOR_CONTROLS at its time_usec, a
    TANDEM_CONTROLLER_STATUS and a TANDEM_ESTIMATE at the parked pose. (A tick's wait for
    its frames is lengthened: the test is about the order, not the clock.)"""
    monkeypatch.setattr(sensor_stack[1].sensors, "tick_wait_s", 60.0)
    net, node, sim, gcs = sensor_stack
    plant = Plant(load_vehicle(), load_sim_config())
    s = plant.state()
    pose = np.vstack([s.quad_pos, s.payload_pos[None]])
    visible = np.ones(3, bool)

    def tick(t_us: int, status: int, imu: int = 0, mocap: int = 0) -> None:
        sim.publish(
            encode_sensor_tick(SensorTick(t_us, 0, status, imu, mocap)), to=keys.FLIGHT_CONTROLLER
        )
        node.handle_pending()

    arm = mav.MAVLink_command_long_message(
        *keys.FLIGHT_CONTROLLER, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    tick(0, mav.TANDEM_SIM_STATUS_WAITING)  # no mocap yet: no estimate, no arming
    gcs.publish(arm)
    node.handle_pending()
    acks = published(net, "COMMAND_ACK")
    assert acks and acks[-1].result != mav.MAV_RESULT_ACCEPTED
    assert not node.commander.armed

    sim.publish(encode_mocap(MocapFrame(0, pose, s.quad_q, visible)), to=keys.FLIGHT_CONTROLLER)
    tick(0, mav.TANDEM_SIM_STATUS_WAITING, mocap=1)
    assert node.sensors.ekf.initialized
    gcs.publish(arm)
    node.handle_pending()
    assert node.commander.armed
    start = len(net.published)
    tick(0, mav.TANDEM_SIM_STATUS_WAITING)  # the armed fc answers the parked state
    commands = published(net, "HIL_ACTUATOR_CONTROLS", start, to=keys.SIMULATOR)
    assert [c.time_usec for c in commands] == [0]
    assert published(net, "TANDEM_CONTROLLER_STATUS", start)
    estimate = published(net, "TANDEM_ESTIMATE")[-1]  # (one per sim time: the parked one)
    assert np.allclose(np.array(estimate.x)[[0, 2, 4]], s.payload_pos, atol=1e-6)
    # the IMU biases, with ESTIMATOR_STATUS: at the start, zero with their turn-on spread
    bias = published(net, "TANDEM_IMU_BIAS")[-1]
    settings = node.sensors.ekf.s
    assert bias.time_usec == estimate.time_usec and published(net, "ESTIMATOR_STATUS")
    assert np.allclose(bias.gyro_bias, estimate.gyro_bias) and np.allclose(bias.accel_bias, 0)
    assert np.allclose(bias.accel_bias_std, settings.accelerometer_bias_initial_std)
    assert np.allclose(bias.gyro_bias_std, settings.gyro_bias_initial_std)

    # one 10 ms step at trim: four gyro samples per quad (400 Hz), one frame, the tick at
    # 10 ms; the tick overtakes its last IMU samples and its frame (Zenoh orders per key
    # only): it waits for both
    start = len(net.published)
    for t_us in range(2500, 7501, 2500):
        for q in range(2):
            sim.publish(
                encode_imu(ImuSample(t_us, q, np.array([0, 0, 9.81]), np.zeros(3))),
                to=keys.FLIGHT_CONTROLLER,
            )
    tick(10_000, mav.TANDEM_SIM_STATUS_RUNNING, imu=8, mocap=1)
    assert not published(
        net, "HIL_ACTUATOR_CONTROLS", start, to=keys.SIMULATOR
    )  # its IMU samples are not in
    for q in range(2):
        sim.publish(
            encode_imu(ImuSample(10_000, q, np.array([0, 0, 9.81]), np.zeros(3))),
            to=keys.FLIGHT_CONTROLLER,
        )
    node.handle_pending()
    assert not published(
        net, "HIL_ACTUATOR_CONTROLS", start, to=keys.SIMULATOR
    )  # nor its mocap frame
    sim.publish(
        encode_mocap(MocapFrame(0, pose, s.quad_q, visible)), to=keys.FLIGHT_CONTROLLER
    )  # captured 10 ms ago
    node.handle_pending()
    commands = published(net, "HIL_ACTUATOR_CONTROLS", start, to=keys.SIMULATOR)
    assert [c.time_usec for c in commands] == [10_000]
    rotors = np.array(commands[0].controls[:8]) * load_vehicle().rotor_speed_max
    assert np.all(np.abs(rotors - plant.trim_rotor_speeds) < 5.0)  # at rest: about trim
    assert node.sensors.off_grid == 0 and node.rejected_messages == 0
    assert node.sensors.lost_waits == 0


def test_a_tick_whose_imu_frame_is_lost_goes_on_after_its_wait(sensor_stack):
    """SensorFeed.ready: a tick waits for its IMU samples up to ``tick_wait_s`` of wall time,
    then goes on without them (the prediction runs on the model there, flagged)."""
    _, node, _, _ = sensor_stack
    feed = node.sensors
    if not feed.ekf.initialized:  # (this test alone: start the filter at the parked pose)
        s = Plant(load_vehicle(), load_sim_config()).state()
        pose = np.vstack([s.quad_pos, s.payload_pos[None]])
        feed.ekf.add_mocap(0, pose, s.quad_q, np.ones(3, bool))
    t_us = feed.ekf.advance_to(0).time_us + 10_000 * 50
    tick = encode_sensor_tick(SensorTick(t_us, 0, mav.TANDEM_SIM_STATUS_RUNNING, 8, 0))
    tick.pack(mav.MAVLink(None, srcSystem=1, srcComponent=25))
    feed.on_tick(tick, 100.0)
    assert feed.ready(100.0 + feed.tick_wait_s / 2) == []
    states = feed.ready(100.0 + 2 * feed.tick_wait_s)
    assert [got.time_usec for got in states] == [t_us]
    assert feed.ekf.advance_to(t_us).flags & mav.TANDEM_ESTIMATOR_IMU_GAP


def test_an_armed_tick_on_a_non_finite_state_keeps_the_last_command(tmp_path):
    """On the truth, armed in HOLD: a state with a non-finite payload is answered with the
    last tick's rotor speeds, the ESTIMATOR failsafe in the status and a CRITICAL text (the
    shell once failed on it: the message was counted rejected and nothing was sent)."""
    from dataclasses import replace

    from messages.state import decode_sim_state, encode_bodies, encode_sim_state

    net = MemoryNetwork()
    node = build_flight_node(config_dir(tmp_path, "truth"), net.bus(*keys.FLIGHT_CONTROLLER))
    sim, gcs = net.bus(*keys.SIMULATOR), net.bus(*keys.GROUND_STATION)
    parked = decode_sim_state(
        encode_bodies(Plant(load_vehicle(), load_sim_config()).state(), 0, 0, 0)
    )
    sim.publish(encode_sim_state(parked), to=keys.FLIGHT_CONTROLLER)
    node.handle_pending()
    gcs.publish(
        mav.MAVLink_command_long_message(
            *keys.FLIGHT_CONTROLLER, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
    )
    sim.publish(encode_sim_state(parked), to=keys.FLIGHT_CONTROLLER)
    node.handle_pending()
    sent = published(net, "HIL_ACTUATOR_CONTROLS", to=keys.SIMULATOR)
    assert node.commander.armed and len(sent) == 1
    start = len(net.published)
    tick_us = round(node.timing.control_period_s * 1e6)
    broken = replace(parked, time_usec=tick_us, payload_pos=np.full(3, np.nan))
    sim.publish(encode_sim_state(broken), to=keys.FLIGHT_CONTROLLER)
    node.handle_pending()
    assert node.rejected_messages == 0
    [held] = published(net, "HIL_ACTUATOR_CONTROLS", start, to=keys.SIMULATOR)
    assert held.time_usec == tick_us and held.controls == sent[0].controls
    [status] = published(net, "TANDEM_CONTROLLER_STATUS", start)
    assert status.failsafe & mav.TANDEM_FAILSAFE_ESTIMATOR
    texts = [m.text for m in published(net, "STATUSTEXT", start)]
    assert any("non-finite state: last command" in t for t in texts)
