"""``tandem-fc``: the flight controller's command line (subcommands).

``tandem-fc design [--config DIR] [--preset NAME] [--json]`` prints the design
figures; ``tandem-fc run [...]`` runs the flight controller node. The node stack
(flight.run and its transport) is imported only when ``run`` is executed. Bad
arguments or configuration: a message on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from common.config import ConfigError
from common.process_exit import dump_stacks_on_abort, exit_now
from messages.dialect import CONTROLLER_IDS


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; subcommands register a ``func(args) -> int``."""
    parser = argparse.ArgumentParser(prog="tandem-fc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    design = sub.add_parser(
        "design",
        help="trim, controllability, spectral radii, QP size",
        description="Trim, controllability rank, open-loop and LQR spectral radii, QP size.",
    )
    design.add_argument("--config", type=Path, default=None, metavar="DIR", help="config directory")
    design.add_argument("--preset", default=None, help="controller.toml preset (e.g. paper)")
    design.add_argument("--json", action="store_true", help="one JSON object on one line")
    design.set_defaults(func=_design)
    run = sub.add_parser(
        "run",
        help="run the 5 Hz flight controller node (MAVLink over Zenoh)",
        description="Run the flight controller: consumes TANDEM_SIM_STATE, publishes "
        "HIL_ACTUATOR_CONTROLS and TANDEM_CONTROLLER_STATUS.",
        epilog="examples:\n  tandem-fc run\n  tandem-fc run --controller lqr --mode realtime\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_run_arguments(run)
    run.set_defaults(func=_run)
    check = sub.add_parser(
        "check-config",
        help="load and check the flight controller's config files, then exit (0 good, 2 bad)",
    )
    check.add_argument("--config", default=None, help="config directory")
    check.add_argument("--preset", default=None, help="controller.toml / timing.toml preset")
    check.set_defaults(func=_check_config)
    return parser


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The ``run`` subcommand's arguments (kept here so parsing needs no node stack)."""
    p.add_argument("--config", help="config directory (default: the project's config/)")
    p.add_argument("--preset", help="controller.toml preset, e.g. paper")
    p.add_argument("--controller", choices=sorted(CONTROLLER_IDS), help="override controller.toml")
    p.add_argument("--mode", choices=["lockstep", "realtime"], help="override timing.toml")
    p.add_argument(
        "--speed",
        type=float,
        help="lockstep mission pace, as tandem-sim's (the state timeout allows for it)",
    )
    p.add_argument("--listen", help="Zenoh listen endpoints, comma-separated")
    p.add_argument("--connect", help="Zenoh connect endpoints, comma-separated")
    p.add_argument("--log-level", default="INFO")


def _run(args: argparse.Namespace) -> int:
    """Every file checked, then the bus opened beside the node's imports and build."""
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    bus_cfg, loop_cpu = _checked_bus_config(args)  # a bad value fails here, without a session
    dump_stacks_on_abort()
    from messages.codec import Codec
    from messages.keys import FLIGHT_CONTROLLER
    from messages.opening import BusOpening

    with BusOpening(bus_cfg, Codec(*FLIGHT_CONTROLLER)) as opening:
        from flight.run import run  # (the node stack: ~1 s of imports)

        code = run(args, opening, loop_cpu)
    exit_now(code)  # closed and written: no module teardown (0.4-1 s with numba loaded)


def _checked_bus_config(args: argparse.Namespace):
    """The fc's BusConfig (the command line's endpoints; may read the truth when it flies on
    it) and its loop CPU (common.loop_cpu), after :func:`_check_config` of every file."""
    from common.loop_cpu import loop_cpu_for
    from common.timing import load_timing
    from messages.config import load_bus_config

    _check_config(args)
    timing = load_timing(args.config, args.preset).overridden(args.mode, args.speed)
    loop_cpu = loop_cpu_for(timing)
    bus_cfg = load_bus_config(args.config, node="flight").with_endpoints(
        listen=tuple(args.listen.split(",")) if args.listen else None,
        connect=tuple(args.connect.split(",")) if args.connect else None,
    )
    if timing.sensors == "truth":  # bus.toml's readers table withholds it otherwise
        bus_cfg = bus_cfg.with_reader("flight")
    return bus_cfg, loop_cpu


def _check_config(args: argparse.Namespace) -> int:
    """Every file tandem-fc run reads, with its loaders (ConfigError: exit 2, file and key)."""
    from common.geofence import load_fence_params
    from common.reach import load_reach
    from common.timing import load_timing
    from common.vehicle import load_vehicle
    from flight.config import load_controller_config
    from flight.node_config import load_node_config

    load_vehicle(args.config)
    load_controller_config(args.config, preset=args.preset)
    load_timing(args.config, args.preset)
    load_node_config(args.config)
    load_reach(args.config)
    load_fence_params(args.config)
    return 0


def _design(args: argparse.Namespace) -> int:
    from flight.design import design_report, format_report

    if args.config is not None and not args.config.is_dir():
        raise ConfigError(f"{args.config}: config directory not found")
    report = design_report(config_dir=args.config, preset=args.preset)
    if args.json:
        print(json.dumps(report, separators=(",", ":")))
    else:
        print(format_report(report, preset=args.preset))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tandem-fc`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage error (2) or --help (0)
        return int(exc.code or 0)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"tandem-fc: config error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
