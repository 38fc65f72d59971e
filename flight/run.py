"""``tandem-fc run``: build the model and both control laws, then run the flight node."""

from __future__ import annotations

import logging
import math
import signal

from common.config import ConfigError
from common.reach import load_reach
from common.timing import load_timing
from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.inner_loop import InnerLoop
from flight.laws import ControlLaw, build_laws
from flight.linearize import discrete_model
from flight.model import PaperModel
from flight.node import FlightNode
from flight.node_config import load_node_config
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import PRED_POINTS
from messages.keys import FLIGHT_CONTROLLER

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


def build_inner_loop(dm, cfg, timing, vehicle) -> InnerLoop | None:
    """The fast loop under the laws (controller.toml ``[inner_loop]``) at timing.toml's
    actuator rate; None when it is off or the actuator rate is the control rate (held)."""
    settings = cfg.inner_loop
    if not settings.enabled or timing.actuator_steps == 1:
        return None
    return InnerLoop(
        dm,
        timing.actuator_period_s,
        timing.control_period_s,
        settings.q_diag,
        settings.r_diag,
        settings.max_correction_rad_s,
        vehicle.rotor_speed_min,
        vehicle.rotor_speed_max,
    )


def run(args) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    vehicle = load_vehicle(args.config)
    cfg = load_controller_config(args.config, preset=args.preset)
    timing = load_timing(args.config, args.preset).overridden(args.mode, args.speed)
    node_cfg = load_node_config(args.config)
    reach = load_reach(args.config)  # geofence and reach: a bad file fails here, at start
    bus_cfg = load_bus_config(args.config, node="flight").with_endpoints(
        listen=tuple(args.listen.split(",")) if args.listen else None,
        connect=tuple(args.connect.split(",")) if args.connect else None,
    )
    dm = discrete_model(vehicle, timing.control_period_s)
    laws = build_laws(dm, cfg, vehicle)
    check_wire_capacity(laws)
    model = PaperModel(vehicle)

    def predict(x, u, duration_s):
        steps = max(1, math.ceil(duration_s / PREDICTION_STEP_S))
        h = duration_s / steps
        return model.simulate(x, u, steps * h, h)

    predict(dm.trim.x, dm.trim.u, PREDICTION_STEP_S)  # compile / load the kernel before flying

    with Bus(bus_cfg, Codec(*FLIGHT_CONTROLLER)) as bus:
        node = FlightNode(
            laws,
            args.controller or cfg.controller,
            vehicle,
            timing,
            node_cfg,
            bus,
            predict,
            build_inner_loop(dm, cfg, timing, vehicle),
        )
        node.reach = reach
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: node.stop())
        node.run()
    return 0
