"""``tandem-fc run``: build the model and both control laws while the bus opens, then run
the flight node (built again for each case a warm campaign stack loads:
MAV_CMD_TANDEM_LOAD_CASE)."""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

from common.config import ConfigError
from common.geofence import FenceParams, load_fence_params
from common.loop_cpu import pin_threads
from common.reach import load_reach
from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.fence_guard import FenceGuard
from flight.force_observer import ForceObserver
from flight.inner_loop import InnerLoop
from flight.laws import ControlLaw, build_laws
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.navigation import TICK_WAIT_S, SensorFeed
from flight.node import FlightNode
from flight.node_config import FlightNodeConfig, load_node_config
from flight.pilot import Pilot
from flight.plan_book import PlanBook
from flight.rt_schedule import CommandSchedule
from flight.target import SteadyStateTarget
from messages.dialect import PRED_POINTS
from messages.opening import BusOpening

if TYPE_CHECKING:
    from messages.bus import Bus

PREDICTION_STEP_S = 1e-3  # RK4 step of the real-time delay compensation


def check_wire_capacity(laws: dict[str, ControlLaw]) -> None:
    """Refuse a horizon longer than TANDEM_CONTROLLER_STATUS's prediction carries (never
    truncate it): ConfigError naming controller.toml's ``horizon``."""
    for law in laws.values():
        if law.horizon_steps > PRED_POINTS - 1:
            raise ConfigError(
                f"controller.toml: horizon: {law.horizon_steps} ticks is more than "
                f"TANDEM_CONTROLLER_STATUS carries ({PRED_POINTS} prediction points: "
                f"horizon <= {PRED_POINTS - 1})"
            )


def laws_config(cfg, timing):
    """The controller config the laws are built from: with the inner loop flying under them,
    its ``disturbance_time_constant_s`` (when > 0) is the MPC's disturbance filter (its force
    observer answers a gust within the tick; the tube nominal follows the MPC's estimate, so a
    fast one made it chase every gust); ``cfg`` unchanged otherwise (held, paper)."""
    tau = cfg.inner_loop.disturbance_time_constant_s
    if not cfg.inner_loop.enabled or timing.actuator_steps == 1 or tau <= 0:
        return cfg
    return dataclasses.replace(
        cfg, offset_free=dataclasses.replace(cfg.offset_free, disturbance_time_constant_s=tau)
    )


def build_inner_loop(dm, cfg, timing, vehicle) -> InnerLoop | None:
    """The fast loop under the laws (controller.toml ``[inner_loop]``) at timing.toml's
    actuator rate; None when it is off or the actuator rate is the control rate (held).
    With ``force_time_constant_s`` > 0 it estimates the body forces and feeds them forward
    through the offset-free target's rest-point map (the MPC's weights)."""
    settings = cfg.inner_loop
    if not settings.enabled or timing.actuator_steps == 1:
        return None
    observer = rest_map = None
    if settings.force_time_constant_s > 0:
        observer = ForceObserver(
            dm, vehicle, timing.actuator_period_s, settings.force_time_constant_s
        )
        rest_map = SteadyStateTarget(dm, cfg.q_diag, cfg.r_diag).rest_map
    return InnerLoop(
        dm,
        timing.actuator_period_s,
        timing.control_period_s,
        settings.q_diag,
        settings.r_diag,
        settings.max_correction_rad_s,
        vehicle.rotor_speed_min,
        vehicle.rotor_speed_max,
        rotor_lag_s=settings.rotor_lag_s,
        observer=observer,
        rest_map=rest_map,
        tube_reset_m=settings.tube_reset_m or None,
        rest_limit_rad=settings.rest_limit_rad,
        command_delay_steps=0 if timing.mode == "lockstep" else 1,
    )


def build_sensor_feed(dm, cfg, timing, vehicle) -> SensorFeed | None:
    """The estimator tandem-fc flies on when timing.toml says ``sensors = "simulated"``
    (controller.toml ``[estimator]``); None when it flies on the simulator's truth."""
    if timing.sensors != "simulated":
        return None
    settings = cfg.estimator
    imu_period_us = round(1e6 / settings.imu_rate_hz)
    if abs(imu_period_us * settings.imu_rate_hz - 1e6) > 1e-6:
        raise ConfigError(
            f"controller.toml: estimator.imu_rate_hz: {settings.imu_rate_hz} Hz is not a whole "
            "number of microseconds per sample"
        )
    from flight.ekf import CableEkf  # (numba: ~0.3 s of imports a truth-fed fc does not pay)

    ekf = CableEkf(settings, PaperModel(vehicle), dm, imu_period_us, vehicle.cable_length)
    ekf.compile_kernels()
    wait_s = TICK_WAIT_S[timing.mode]
    return SensorFeed(ekf, round(1e6 / settings.estimate_rate_hz), vehicle.cable_length, wait_s)


def build_flight_node(
    config_dir,
    bus,
    preset: str | None = None,
    controller: str | None = None,
    mode: Literal["lockstep", "realtime"] | None = None,
    speed: float | None = None,
) -> FlightNode:
    """tandem-fc's node from the files of ``config_dir`` (``preset`` applied; ``controller``,
    ``mode``, ``speed``: the command line's overrides) on ``bus`` (a real
    :class:`messages.bus.Bus`, or a :class:`messages.memory_bus.MemoryBus` in tests); a bad
    file raises ConfigError here, before anything flies."""
    return flight_node_builder(config_dir, preset, controller, mode, speed)(bus)


def flight_node_builder(
    config_dir,
    preset: str | None = None,
    controller: str | None = None,
    mode: Literal["lockstep", "realtime"] | None = None,
    speed: float | None = None,
) -> Callable[[Bus], FlightNode]:
    """:func:`build_flight_node` in two steps: everything but the bus now (the laws, the QP,
    the kernels: the work a bus's open waits beside), then ``builder(bus)`` the node."""
    vehicle = load_vehicle(config_dir)
    cfg = load_controller_config(config_dir, preset=preset)
    timing = load_timing(config_dir, preset).overridden(mode, speed)
    node_cfg = load_node_config(config_dir)
    reach = load_reach(config_dir)  # geofence and reach: a bad file fails here, at start
    dm = discrete_model(vehicle, timing.control_period_s)
    laws = build_laws(dm, laws_config(cfg, timing), vehicle)
    check_wire_capacity(laws)
    models: list[PaperModel] = []  # (made at the first prediction: numba's import with it)

    def predict(x, u, duration_s):
        if not models:
            models.append(PaperModel(vehicle))
        steps = max(1, math.ceil(duration_s / PREDICTION_STEP_S))
        h = duration_s / steps
        return models[0].simulate(x, u, steps * h, h)

    if timing.mode == "realtime":  # (lockstep predicts nothing: no model, no numba)
        predict(dm.trim.x, dm.trim.u, PREDICTION_STEP_S)  # load the kernel before flying
    inner = build_inner_loop(dm, cfg, timing, vehicle)
    sensors = build_sensor_feed(dm, cfg, timing, vehicle)
    pilot = build_pilot(laws, controller or cfg.controller, timing, node_cfg, predict, inner)
    fence = build_fence(load_fence_params(config_dir), reach)
    return lambda bus: FlightNode(pilot, vehicle, timing, node_cfg, bus, fence, reach, sensors)


def build_pilot(laws, controller: str, timing, node_cfg: FlightNodeConfig, predict, inner):
    """The laws with ``controller`` flying, their command schedule (``predict``: the
    real-time delay compensation) and the plans under the inner loop ``inner`` (None:
    each tick's rotor speeds held)."""
    plans = PlanBook(
        inner,
        round(timing.actuator_period_s * 1e6),
        round(timing.control_period_s * 1e6),
        timing.mode == "lockstep",
    )
    schedule = CommandSchedule(timing.control_period_s, node_cfg.realtime_min_lead_s, predict)
    return Pilot(laws, controller, schedule, plans)


def build_fence(params: FenceParams, reach) -> FenceGuard:
    """The uploaded geofence's guard with geofence.toml's parameters, inside reach's box."""
    return FenceGuard(params.action, params.max_hor_dist_m, params.max_ver_dist_m, reach[1])


def run(args, opening: BusOpening, loop_cpu: int | None = None) -> int:
    """Build the node while ``opening`` (the fc's bus, flight.__main__) opens, pin it to
    ``loop_cpu`` (common.loop_cpu), then fly it until a signal; each warm campaign case
    (LOAD_CASE) gets a node built afresh."""
    builder = flight_node_builder(args.config, args.preset, args.controller, args.mode, args.speed)
    bus = opening.result()
    build = lambda: build_flight_node(  # noqa: E731
        args.config, bus, args.preset, args.controller, args.mode, args.speed
    )
    nodes = [builder(bus)]
    pin_threads(loop_cpu)  # built: the lockstep loop's CPU from here on
    stopping = threading.Event()

    def on_signal(*_) -> None:
        stopping.set()
        nodes[-1].stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    while not stopping.is_set():
        nodes[-1].run()
        if stopping.is_set() or nodes[-1].load_case_from is None:
            break
        next_case(nodes, build)
    return 0


def next_case(nodes: list[FlightNode], build) -> None:
    """MAV_CMD_TANDEM_LOAD_CASE (a warm campaign stack): ``build()`` the node again from the
    config directory, as a fresh tandem-fc would (every estimator, law, integrator, counter
    and failsafe new; the bus and the compiled kernels kept), then retire the old one. A
    config the loaders refuse leaves the old node, reset, and a FAILED answer."""
    old = nodes[-1]
    sender = old.load_case_from
    assert sender is not None
    try:
        new = build()
    except (ConfigError, ValueError) as exc:
        old.answer_load_case(sender, str(exc))
        return
    old.close()
    nodes[:] = [new]
    new.answer_load_case(sender)
