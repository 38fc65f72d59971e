"""tandem-sim: the simulator process (``tandem-sim --help``)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from common.config import ConfigError, config_path
from common.loop_cpu import loop_cpu_for, pin_threads
from common.process_exit import dump_stacks_on_abort, exit_now
from common.timing import load_timing
from common.vehicle import load_vehicle
from messages.config import load_bus_config
from sim.config import load_sim_config


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tandem-sim",
        description="Physics simulator of the tandem SIL stack: publishes TANDEM_SIM_STATE, "
        "consumes HIL_ACTUATOR_CONTROLS over Zenoh.",
        epilog="examples:\n  tandem-sim\n  tandem-sim --mode realtime\n  tandem-sim --speed 1\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="config directory (default: the project's config/)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], help="override timing.toml")
    p.add_argument("--speed", type=float, help="lockstep speed factor (0 = as fast as possible)")
    p.add_argument("--preset", help="timing.toml preset, e.g. paper (5 Hz rotor commands, held)")
    p.add_argument("--listen", help="Zenoh listen endpoints, comma-separated")
    p.add_argument("--connect", help="Zenoh connect endpoints, comma-separated")
    p.add_argument("--log-level", default="INFO")
    p.add_argument(
        "--check-config",
        action="store_true",
        help="load and check the simulator's config files, then exit (0 good, 2 bad)",
    )
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    try:
        vehicle = load_vehicle(args.config)
        timing = load_timing(args.config, args.preset).overridden(args.mode, args.speed)
        loop_cpu = loop_cpu_for(timing)
        sim_cfg = load_sim_config(args.config)
        if timing.sensors == "simulated":
            sim_cfg.sensors.check_timing(timing, str(config_path(args.config, "sim.toml")))
        bus_cfg = load_bus_config(
            args.config, node="simulator", verify_keyring=not args.check_config
        )
        bus_cfg = bus_cfg.with_endpoints(
            listen=tuple(args.listen.split(",")) if args.listen else None,
            connect=tuple(args.connect.split(",")) if args.connect else None,
        )
        if timing.sensors == "truth":  # the fc flies on the truth: it may read it
            bus_cfg = bus_cfg.with_reader("flight")
    except ConfigError as exc:
        print(f"tandem-sim: config error: {exc}", file=sys.stderr)
        return 2
    if args.check_config:
        return 0
    dump_stacks_on_abort()
    from messages.codec import Codec  # the transport and the physics only for a real start
    from messages.keys import SIMULATOR
    from messages.opening import BusOpening

    with BusOpening(bus_cfg, Codec(*SIMULATOR)) as opening:  # (its wait beside the build)
        from sim.case import SimCase
        from sim.node import SimNode
        from sim.plant import Plant

        plant = Plant(vehicle, sim_cfg)
        SimCase(plant, sim_cfg.node, timing).compile_kernels()  # loaded while the bus opens
        bus = opening.result()
        node = SimNode(
            plant, vehicle, timing, sim_cfg.node, bus, config_dir=args.config, stall_dumps=True
        )
        pin_threads(loop_cpu)  # built: the lockstep loop's CPU from here on
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: node.stop())
        node.run()
    exit_now(0)  # closed and written: no module teardown (0.4-1 s with numba loaded)


if __name__ == "__main__":
    sys.exit(main())
