"""tandem-gcs: the ground-station CLI: parses the arguments, calls the ground library, prints.

The flight protocol is :mod:`ground.flight`, a command's session :mod:`ground.connect`, the
one-shot operations :mod:`ground.operations`, status :mod:`ground.status`, the stack of
``up`` and ``demo`` :mod:`ground.up`, trajectories :mod:`ground.trajectory_spec`. Exit codes
(:mod:`ground.flight`'s constants): 0 done / flight completed, 1 flight diverged or refused by
the vehicle, 2 usage or input error, 3 no connection (no tandem-fc heard, no answer).
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import time
from pathlib import Path

from common.config import ConfigError
from common.reach import load_reach
from ground import launcher, operations, status, trajectory_spec, up
from ground.campaign import cli as campaign_cli
from ground.connect import Target, open_session, require_stack, stack_probes
from ground.flight import (
    CONNECT_TIMEOUT_S,
    DEFAULT_BLEND_S,
    EXIT_NO_LINK,
    EXIT_OK,
    EXIT_USAGE,
    FlightError,
    FlightOptions,
    UsageError,
    fly,
)
from ground.flight_result import FlightSummary
from ground.summary import summary_table
from ground.texts import TextPrinter, eprint
from ground.trajectory_spec import TrajectorySpec
from messages import keyadmin, keys, ports
from messages.dialect import CONTROLLER_IDS

CONTROLLERS = sorted(CONTROLLER_IDS)

EXAMPLES = """examples:
  tandem-gcs demo                         # local stack, paper spiral from the step start
  tandem-gcs up                           # sim, fc, recorder, tandem-mavlink; Ctrl-C stops all
  tandem-gcs status
  tandem-gcs fly spiral --period 20       # blended in from where the payload is
  tandem-gcs fly figure8 --controller lqr --json
  tandem-gcs fly csv waypoints.csv        # columns t,x,y,z (s, m), header required
  tandem-gcs goto 0.5 0 1
"""


def target(args) -> Target:
    """The stack a command's ``--config`` / ``--connect`` / ``--port-offset`` (/ ``--drop``)
    name."""
    return Target(
        args.config,
        args.connect,
        getattr(args, "port_offset", None),
        getattr(args, "drop", 0.0),
        getattr(args, "drop_seed", 0),
    )


def session(args, **how):
    """The command's ground session (:func:`ground.connect.open_session`)."""
    return open_session(target(args), **how)


# ------------------------------------------------------------------------- commands
def cmd_status(args) -> int:
    """One shot: the nodes' probes, then each running node asked for its heartbeat and heard
    (:func:`ground.status.gather`); exit 3 when the fc is down."""
    probes = stack_probes(target(args))
    require_stack(target(args), probes, ())
    # opened at once (it waits for the heartbeats it asks for); closed without the linger
    # when every request was answered: ~0.6 s in all (was 1.1 s with both)
    s = session(args, heartbeat=False, need=None, wait_peers=False)
    answered = False
    try:
        answered, drops = status.gather(s, probes)
        offset = ports.port_offset(args.port_offset)
        print(status.status_text(s.link, args.config, offset, probes))
        print(status.drops_text(drops))
        return EXIT_OK if s.link.alive("fc") else EXIT_NO_LINK
    finally:
        s.close(linger=not answered)


def cmd_watch(args) -> int:
    with session(args, heartbeat=False, on_text=TextPrinter()) as s:
        s.require_fc(args.timeout)
        offset = ports.port_offset(args.port_offset)
        try:
            while True:
                print("\033[2J\033[H" + status.status_text(s.link, args.config, offset), flush=True)
                time.sleep(args.interval)
        except KeyboardInterrupt:
            return EXIT_OK


def cmd_ping(args) -> int:
    # a probe listens nowhere: inside a node's container it must not take the node's port
    identity = keyadmin.NAMES[args.as_identity]
    require_stack(target(args), stack_probes(target(args), identity), (), waits=True)
    with session(args, heartbeat=False, identity=identity, listen=(), need=None) as s:
        return EXIT_OK if s.link.wait_for(args.node, args.timeout) else EXIT_NO_LINK


def _on_fc(args, operation) -> int:
    """``operation(session)`` once the fc is heard, the nodes' texts shown."""
    with session(args, on_text=TextPrinter()) as s:
        s.require_fc(args.timeout)
        return operation(s)


def cmd_arm(args) -> int:
    return _on_fc(args, lambda s: operations.arm(s.link))


def cmd_disarm(args) -> int:
    return _on_fc(args, lambda s: operations.disarm(s.link, args.force))


def cmd_hold(args) -> int:
    return _on_fc(args, lambda s: operations.hold(s.link))


def cmd_land(args) -> int:
    """LAND (:func:`ground.operations.land`): exit 0 once parked."""
    return _on_fc(args, lambda s: operations.land(s.link, args.land_timeout))


def cmd_reset(args) -> int:
    """RESET to the simulator and the fc (:func:`ground.operations.reset`)."""
    return _on_fc(args, lambda s: operations.reset(s, args.timeout))


def cmd_goto(args) -> int:
    """A blended move of the payload to X Y Z, then HOLD (:func:`ground.operations.goto` for
    the exit codes)."""
    goal = operations.checked_goto_target((args.x, args.y, args.z), load_reach(args.config)[1])
    texts: queue.Queue = queue.Queue()

    def on_text(compid, severity, text):
        printer(compid, severity, text)
        if compid == keys.FLIGHT_CONTROLLER.compid:
            texts.put(text)

    printer = TextPrinter()
    with session(args, on_text=on_text) as s:
        printer.link = s.link
        s.require_fc(args.timeout)
        return operations.goto(s, goal, texts, not args.no_wait, args.goto_timeout)


# ----------------------------------------------------------------------------- fly
def flight_options(args, spec: TrajectorySpec) -> FlightOptions:
    """The :class:`FlightOptions` of ``fly`` / ``demo`` arguments flying ``spec``."""
    return spec.options(
        controller=args.controller,
        timeout_s=args.timeout,
        wall_timeout_s=args.wall_timeout,
        preset=getattr(args, "preset", None),
    )


def print_summary(summary: FlightSummary, as_json: bool) -> None:
    print(summary.to_json() if as_json else summary_table(summary))


def cmd_fly(args) -> int:
    spec = TrajectorySpec.from_args(args)
    traj = spec.build()  # input errors exit 2 before anything is sent
    with session(args, on_text=TextPrinter()) as s:
        summary, code = fly(s, traj, flight_options(args, spec), on_progress=eprint)
    print_summary(summary, args.json)
    return code


# ------------------------------------------------------------------------ up / demo
def cmd_up(args) -> int:
    """Start the stack and supervise it (:func:`ground.up.up`)."""
    return up.up(up.StackOptions.from_args(args))


def cmd_demo(args) -> int:
    """The paper's spiral from the step start on a stack of its own, then its summary."""
    spec = TrajectorySpec.of("spiral", blend=0.0)
    with launcher.Stack(Path(args.log_dir) if args.log_dir else None) as stack:
        started = up.start_stack(up.StackOptions.from_args(args), stack)
        with session(args, on_text=TextPrinter(), need=None) as s:
            up.wait_stack(s.link.alive, stack, started)
            summary, code = fly(
                s, spec.build(), flight_options(args, spec), on_progress=eprint,
                on_heard=stack.terminate,  # the nodes stop while the summary is computed
            )  # fmt: skip
            s.close(linger=False)  # what it sent was answered: no close_linger before the stop
        codes = stack.stop()
    if any(c not in (0, -signal.SIGTERM) for c in codes.values()):
        eprint(f"warning: node exit codes {codes}")
    print_summary(summary, args.json)
    return code


# ---------------------------------------------------------------------------- parser
def package_version() -> str:
    """The installed tandem package's version (pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tandem")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tandem-gcs",
        description="Ground station for the tandem SIL stack (MAVLink over Zenoh).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXAMPLES,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", help="config directory (default: the project's config/)")
    common.add_argument("--connect", help="Zenoh endpoints to connect to, comma-separated")
    common.add_argument(
        "--port-offset",
        type=int,
        default=None,
        metavar="N",
        help=f"the stack's ports moved by N (up: start it so; default ${ports.PORT_OFFSET_ENV} "
        "or 0): stacks side by side",
    )
    common.add_argument(
        "--timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        help=f"seconds to wait for the vehicle (default {CONNECT_TIMEOUT_S:.0f})",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    cmds: dict[str, argparse.ArgumentParser] = {}

    def add(name, func, help_, examples="", parents=(common,)):
        sp = sub.add_parser(
            name,
            parents=list(parents),
            help=help_,
            description=help_,
            epilog=("examples:\n" + examples) if examples else None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(func=func)
        return sp

    for name, func, help_, example in (
        ("status", cmd_status, "one-shot status: nodes alive, mode, armed, payload, last tick", ""),
        ("watch", cmd_watch, "live status, refreshing", " --interval 1"),
        ("ping", cmd_ping, "exit 0 when the node's heartbeat is heard (healthchecks)", " --node fc"),
        ("arm", cmd_arm, "arm the vehicle (HOLD at the current payload position)", ""),
        ("disarm", cmd_disarm, "disarm (refused in flight unless --force)", " --force"),
        ("hold", cmd_hold, "hold the payload where it is", ""),
        ("land", cmd_land, "fly the payload back to the start pose and disarm; the simulator "
         "parks it (WAITING)", ""),
        ("reset", cmd_reset, "park the vehicle at the start pose at once (also after a "
         "divergence), disarmed", ""),
    ):  # fmt: skip
        cmds[name] = add(name, func, help_, f"  tandem-gcs {name}{example}\n")
    cmds["watch"].add_argument("--interval", type=float, default=0.5, help="refresh period, s")
    pg = cmds["ping"]
    pg.add_argument("--node", choices=["sim", "fc", "recorder"], required=True)
    pg.add_argument(
        "--as",
        dest="as_identity",
        choices=sorted(keyadmin.NAMES),
        default="gcs",
        help="listen as this identity (its key and TLS certificate): a compose healthcheck "
        "pings as the container's own node, whose certificate is the only one it holds",
    )
    disarm_help = "disarm even in flight (motors off)"
    cmds["disarm"].add_argument("--force", action="store_true", help=disarm_help)
    cmds["land"].add_argument(
        "--land-timeout", type=float, default=120.0, help="give up after this many s (default 120)"
    )
    g = add(
        "goto",
        cmd_goto,
        "blended move of the payload to X Y Z (m, z up), then HOLD; waits for arrival (exit 0; "
        "1 refused, interrupted or not reached)",
        "  tandem-gcs goto 0.5 0 1\n  tandem-gcs goto 0 0 1 --no-wait\n",
    )
    for axis in "xyz":
        g.add_argument(axis, type=float, metavar=axis.upper())
    g.add_argument("--no-wait", action="store_true", help="send the target and exit at once")
    g.add_argument(
        "--goto-timeout",
        type=float,
        default=120.0,
        help="exit 1 when not reached after this many s (default 120; the move goes on)",
    )

    fly_common = argparse.ArgumentParser(add_help=False)
    fly_common.add_argument(
        "--no-blend",
        action="store_true",
        help="start the reference where it starts (the paper's step start)",
    )
    fly_common.add_argument(
        "--blend",
        type=float,
        default=None,
        help=f"blend-in time, s (default {DEFAULT_BLEND_S:g}, lengthened up to 4x when the "
        "vehicle could not fly it from where the payload is)",
    )
    fly_common.add_argument("--controller", choices=CONTROLLERS, help="switch control law first")
    fly_common.add_argument(
        "--json", action="store_true", help="print the summary as one JSON line on stdout"
    )
    fly_common.add_argument(
        "--wall-timeout", type=float, default=None, help="give up after this many wall seconds"
    )
    fly_common.add_argument(
        "--preset",
        default=None,
        help="the preset the stack flies (tandem-fc --preset): judged on limits.toml's"
        " [presets.NAME] (paper, held: also on the paper's bands)",
    )
    fly_common.add_argument("--drop", type=float, default=0.0, help=argparse.SUPPRESS)
    fly_common.add_argument("--drop-seed", type=int, default=0, help=argparse.SUPPRESS)
    f = add(
        "fly",
        cmd_fly,
        "upload a trajectory, fly it, print a summary",
        "  tandem-gcs fly spiral --radius 1 --period 20\n  tandem-gcs fly csv path.csv --json\n",
    )
    fsub = f.add_subparsers(dest="trajectory", required=True, metavar="TRAJECTORY")

    def add_traj(name, help_, examples):
        sp = fsub.add_parser(
            name,
            parents=[common, fly_common],
            help=help_,
            description=help_,
            epilog="examples:\n" + examples,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(func=cmd_fly)
        return sp

    for kind, help_, example in (
        ("spiral", "x = r cos(2 pi t/T), y = r sin(2 pi t/T), z = c t", "spiral --no-blend"),
        ("figure8", "x = a sin(2 pi t/T), y = (a/2) sin(4 pi t/T)", "figure8 --period 20"),
        ("line", "straight line from the payload to X Y Z", "line 1 0 0.5"),
        ("csv", "timed waypoints from a CSV (header t,x,y,z; s and m)", "csv mission.csv"),
    ):
        trajectory_spec.add_arguments(add_traj(kind, help_, f"  tandem-gcs fly {example}\n"), kind)

    stack_common = argparse.ArgumentParser(add_help=False)
    up.add_arguments(stack_common)
    u = sub.add_parser(
        "up",
        parents=[common, stack_common],
        help="start tandem-sim, tandem-fc, the recorder and tandem-mavlink; Ctrl-C stops them all",
        description="start tandem-sim, tandem-fc, the recorder and tandem-mavlink (unless\n"
        "--no-mavlink); 'stack up' once each of them answers; exit 3 when one is lost, 2 on a\n"
        "config error (every config file is checked before anything starts); Ctrl-C stops\n"
        "them all",
        epilog="examples:\n  tandem-gcs up\n  tandem-gcs up --realtime\n"
        "  tandem-gcs up --port-offset 100   # a second stack beside the first\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    u.add_argument("--realtime", action="store_true", help="wall-clock mode instead of lockstep")
    u.add_argument(
        "--no-mavlink", dest="mavlink", action="store_false", help=f"do not start {up.MAVLINK_HELP}"
    )
    u.add_argument(
        "--viewer",
        action="store_true",
        help="also serve Rerun's web viewer, streaming the bus live (prints its URL)",
    )
    u.add_argument(
        "--viewer-port",
        type=int,
        default=up.VIEWER_WEB_PORT,
        help=f"web viewer port (default {up.VIEWER_WEB_PORT}; its gRPC port is the next one)",
    )
    u.set_defaults(func=cmd_up)
    dm = sub.add_parser(
        "demo",
        parents=[common, stack_common],
        help="up + fly the paper's spiral from the step start + summary + down",
        description="up + fly the paper's spiral from the step start + summary",
        epilog="examples:\n  tandem-gcs demo\n  tandem-gcs demo --json\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dm.add_argument("--json", action="store_true", help="summary as one JSON line on stdout")
    dm.add_argument(
        "--mavlink",
        action="store_true",
        help=f"also start {up.MAVLINK_HELP} (a client connected paces the lockstep flight to "
        "real time)",
    )
    dm.add_argument("--wall-timeout", type=float, default=None, help=argparse.SUPPRESS)
    dm.set_defaults(func=cmd_demo, realtime=False, blend=None, drop=0.0, drop_seed=0)
    add_telemetry_commands(sub, add)
    return p


# ------------------------------------------------------- record / report / compare
def add_telemetry_commands(sub, add_command) -> None:
    """``record`` (tandem-recorder's), ``report``, ``compare`` (rerun and matplotlib load only when
    they run), ``campaign``, ``keys``."""

    def add(name, func, help_, examples):
        sp = add_command(name, func, help_, examples, parents=())
        sp.add_argument("--config", help="config directory (default: the project's config/)")
        return sp

    sub.add_parser(
        "record",
        add_help=False,  # main() hands every argument to tandem-recorder (its --help too)
        help="record every tandem message to a Rerun file per flight (tandem-recorder; "
        "SIGINT/SIGTERM: flush, close)",
    )
    rp = add(
        "report",
        _telemetry("report", "run_report"),
        "flight summary and the paper's figures from a recording",
        "  tandem-gcs report recordings/FILE.rrd --out figures/ --json\n",
    )
    rp.add_argument("file", help="a .rrd written by tandem-gcs record")
    rp.add_argument("--out", help="directory for the PNG figures (default: next to FILE)")
    rp.add_argument("--json", action="store_true", help="summary as one JSON line on stdout")
    rp.add_argument(
        "--preset", default=None, help="the preset the flight flew: judged on its limits.toml table"
    )
    c = add(
        "compare",
        _telemetry("compare", "run_compare"),
        "fly MPC and LQR on the spiral (step start) and figure-eight (blend-in); table + figures",
        "  tandem-gcs compare --out docs/paper\n",
    )
    c.add_argument("--out", default="comparison", help="output directory (default comparison/)")
    c.add_argument("--spiral-duration", type=float, default=30.0, help="s (default 30)")
    c.add_argument("--figure8-duration", type=float, default=30.0, help="s (default 30)")
    campaign_cli.add_subcommand(sub, _telemetry("campaign.runner", "run_campaign"))
    k = sub.add_parser(
        "keys",
        help="list, create or rotate the bus key ring",
        description="The bus key ring: list, create (also done by up/demo), rotate.",
        epilog="examples:\n  tandem-gcs keys list\n  tandem-gcs keys rotate gcs\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    keyadmin.add_arguments(k)
    k.set_defaults(func=keyadmin.run)


def _telemetry(module: str, name: str):
    def run(args) -> int:
        import importlib

        return getattr(importlib.import_module(f"ground.{module}"), name)(args)

    return run


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["record"]:  # the recorder is its own process package: run it in this pid
        os.execv(sys.executable, [sys.executable, "-m", "recorder", *argv[1:]])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, ports.PortOffsetError) as exc:
        eprint(f"tandem-gcs: error: {exc}")
        return EXIT_USAGE
    except ConfigError as exc:
        eprint(f"tandem-gcs: config error: {exc}")
        return EXIT_USAGE
    except FlightError as exc:
        eprint(f"tandem-gcs: {exc}")
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return _stdout_gone()


def _stdout_gone() -> int:
    """stdout's reader left (``tandem-gcs report --json | head``): no traceback, and none at
    exit when Python flushes stdout (it is pointed at /dev/null); exit 141 as for SIGPIPE."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 128 + signal.SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
