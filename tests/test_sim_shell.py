"""tandem-sim's shell on the in-memory bus (messages/memory_bus.py), in real time: a SimNode in a
thread, a fc and a ground station as MemoryBus sessions beside it exchanging real MAVLink
frames. The loops' decisions have their own tests (tests/test_sim_gates.py); this one drives the
node itself: the first armed command starts the physics, a RESET parks it, and an armed
command sent before the fc heard of the park (answering a state of the flight before it) does
not start it again; one answering the parked state does."""

from __future__ import annotations

import threading
import time

import pytest

from common.timing import TimingConfig
from common.vehicle import load_vehicle
from messages import keys
from messages.dialect import mavlink as mav
from messages.memory_bus import MemoryNetwork
from sim.config import load_sim_config
from sim.node import SimNode
from sim.plant import Plant
from tests.sil import wait_until

VEHICLE = load_vehicle()
CONFIG = load_sim_config()
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
WAITING, RUNNING = mav.TANDEM_SIM_STATUS_WAITING, mav.TANDEM_SIM_STATUS_RUNNING


@pytest.fixture
def stack():
    """(the node, the fc's bus, the ground's bus, the states the fc heard)."""
    net = MemoryNetwork()
    plant = Plant(VEHICLE, CONFIG)
    node = SimNode(
        plant, VEHICLE, TimingConfig(mode="realtime", sensors="truth"), CONFIG.node,
        net.bus(*keys.SIMULATOR),  # type: ignore[arg-type]
    )  # fmt: skip
    fc, gcs = net.bus(*keys.FLIGHT_CONTROLLER), net.bus(*keys.GROUND_STATION)
    states: list = []
    fc.subscribe(["TANDEM_SIM_STATE"], lambda m, k: states.append(m), sender=keys.SIMULATOR)
    runner = threading.Thread(target=node.run, name="sim")
    runner.start()
    try:
        yield node, fc, gcs, states
    finally:
        node.stop()
        runner.join(10)
    assert not runner.is_alive()


def command(plant_trim, time_usec: int):
    controls = (plant_trim / VEHICLE.rotor_speed_max).tolist() + [0.0] * 8
    return mav.MAVLink_hil_actuator_controls_message(time_usec, controls, ARMED, 1)


def test_a_parked_simulator_starts_only_on_a_command_answering_the_parked_state(stack):
    node, fc, gcs, states = stack
    trim = node.plant.trim_rotor_speeds
    assert wait_until(lambda: states and states[-1].sim_status == WAITING)
    # the fc's first: the parked state's time
    fc.publish(command(trim, states[-1].time_usec), to=keys.SIMULATOR)
    assert wait_until(lambda: states[-1].sim_status == RUNNING and states[-1].time_usec > 200_000)
    flown_us = states[-1].time_usec
    gcs.publish(
        mav.MAVLink_command_long_message(
            *keys.SIMULATOR, mav.MAV_CMD_TANDEM_RESET, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    assert wait_until(lambda: states[-1].sim_status == WAITING and states[-1].time_usec == 0)
    stale_before = node.case.stale_commands
    # sent before the fc heard of the park
    fc.publish(command(trim, flown_us + 20_000), to=keys.SIMULATOR)
    time.sleep(0.3)  # 15 state periods: the physics would have run
    assert states[-1].sim_status == WAITING and states[-1].time_usec == 0
    assert node.case.stale_commands == stale_before + 1
    # the answer to the parked state starts it again
    fc.publish(command(trim, 0), to=keys.SIMULATOR)
    assert wait_until(lambda: states[-1].sim_status == RUNNING and states[-1].time_usec > 0)


def test_in_lockstep_stale_commands_are_no_commands_the_flight_pauses():
    """Lockstep: an fc that answers only states it answered already (stale time_usec) steps
    nothing, and the simulator pauses after command_timeout_s as if it had heard nothing;
    its state copies go out meanwhile (the wait never times out while commands come)."""
    net = MemoryNetwork()
    plant = Plant(VEHICLE, CONFIG)
    timing = TimingConfig(mode="lockstep", sensors="truth", idle_speed_factor=0.0)
    node = SimNode(plant, VEHICLE, timing, CONFIG.node, net.bus(*keys.SIMULATOR))  # type: ignore[arg-type]
    fc = net.bus(*keys.FLIGHT_CONTROLLER)
    states: list = []  # addressed to the fc
    copies: list = []  # the recorder's
    fc.subscribe(["TANDEM_SIM_STATE"], lambda m, k: states.append(m), addressed=True)
    net.bus(*keys.RECORDER).subscribe(["TANDEM_SIM_STATE"], lambda m, k: copies.append(m))
    runner = threading.Thread(target=node.run, name="sim")
    runner.start()
    trim = plant.trim_rotor_speeds
    try:
        assert wait_until(lambda: states and states[-1].sim_status == WAITING)
        fc.publish(command(trim, 0), to=keys.SIMULATOR)  # starts the physics: one step
        assert wait_until(lambda: states[-1].sim_status == RUNNING)
        end = time.monotonic() + CONFIG.node.command_timeout_s + 1.0
        while time.monotonic() < end and states[-1].sim_status == RUNNING:
            fc.publish(command(trim, 0), to=keys.SIMULATOR)  # answers tick 0 again: stale
            time.sleep(0.02)
        assert states[-1].sim_status == mav.TANDEM_SIM_STATUS_PAUSED
        assert node.case.stale_commands > 10
        assert wait_until(lambda: copies and copies[-1].sim_status == mav.TANDEM_SIM_STATUS_PAUSED)
    finally:
        node.stop()
        runner.join(10)
    assert not runner.is_alive()
