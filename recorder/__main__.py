"""``tandem-recorder`` (``tandem-gcs record`` runs it): record every tandem message to a Rerun
file per flight; SIGINT/SIGTERM flush and close. Exit 0 when every message was logged, 1 when
some were dropped, 2 on a config error, 3 when its bus endpoint is taken, 4 on a write error."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from common.config import ConfigError
from common.process_exit import dump_stacks_on_abort, exit_now
from messages.ports import PORT_OFFSET_ENV, PortOffsetError

LOG = logging.getLogger("tandem.recorder")
EXIT_OK, EXIT_NOT_ALL_LOGGED, EXIT_PORT_TAKEN, EXIT_WRITE_ERROR = 0, 1, 3, 4
BUS_POLL_S = 0.02  # s: the recorder takes its frames from the bus in blocks (messages.bus poll_s):
# one thread wake-up per 20 ms instead of one per frame (half its receive CPU, measured)
RUN_AS_ENV = "TANDEM_RECORDER_USER"  # "uid:gid": started as root, own the folder, run as them
HOST_DIR_ENV = "TANDEM_RECORDINGS_HOST_DIR"  # the output folder's path on the host


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tandem-recorder",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
        epilog="examples:\n  tandem-gcs record\n"
        "  tandem-gcs record --connect rerun+http://127.0.0.1:9876/proxy\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="config directory (default: the project's config/)")
    p.add_argument(
        "--port-offset",
        type=int,
        default=None,
        metavar="N",
        help=f"the stack's bus ports moved by N (default ${PORT_OFFSET_ENV} or 0)",
    )
    p.add_argument("--out", help="output directory (default: recorder.toml out_dir)")
    p.add_argument("--connect", metavar="URL", help="also stream to a Rerun viewer (gRPC URL)")
    p.add_argument("--no-file", action="store_true", help="write no file (viewer only)")
    p.add_argument("--name", help="one file OUT/NAME.rrd for the whole session, no rotation")
    p.add_argument("--bus-connect", help="Zenoh endpoints to connect to, comma-separated")
    p.add_argument(
        "--check-config", action="store_true", help="check recorder.toml and exit (0 good, 2 bad)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.check_config:
            from common.config import resolve_config_dir
            from recorder.config import load_recorder_config

            load_recorder_config(resolve_config_dir(args.config))
            return 0
        dump_stacks_on_abort()
        code = run_record(args)
    except ConfigError as exc:
        print(f"tandem-recorder: config error: {exc}", file=sys.stderr)
        return 2
    except PortOffsetError as exc:
        print(f"tandem-recorder: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    # every file closed and merged, the bus closed: no module teardown (rerun's and numpy's:
    # the exit after SIGTERM 0.27-0.32 s -> 0.11-0.17 s, bench/node_exit.py)
    exit_now(code)


def run_as(spec: str, out_dir: Path) -> None:
    """Started as root (a container): create ``out_dir``, give it to uid:gid ``spec`` when root
    owns it (a folder the container engine created), then drop to that user for good."""
    try:
        uid, gid = (int(x) for x in spec.split(":"))
    except ValueError:
        raise ConfigError(f"{RUN_AS_ENV}={spec!r}: expected uid:gid") from None
    if os.geteuid() != 0:
        return  # already someone: nothing to give away
    out_dir.mkdir(parents=True, exist_ok=True)
    if out_dir.stat().st_uid == 0:
        os.chown(out_dir, uid, gid)
        LOG.info("gave %s to %d:%d", out_dir, uid, gid)
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)


def run_record(args) -> int:
    """``tandem-gcs record``: run until SIGINT/SIGTERM; exit 0 when every message was logged,
    1 when some were dropped, 3 when its bus endpoint is taken, 4 on a write error. With
    ``TANDEM_PORT_OFFSET`` (or ``--port-offset``) and no endpoints of its own in the
    environment it joins the stack moved by that offset."""
    from common.bounds import load_bounds
    from common.config import resolve_config_dir
    from common.vehicle import load_vehicle
    from messages import keys, ports
    from messages.codec import Codec
    from messages.config import CONNECT_ENV, LISTEN_ENV, load_bus_config
    from messages.dialect import mavlink as mav
    from messages.opening import BusOpening
    from recorder.config import load_recorder_config

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    config_dir = resolve_config_dir(args.config)
    cfg = load_recorder_config(config_dir)
    if cfg.nice:  # before Rerun's import: the start's CPU goes to the loops first
        LOG.info("nice %d: the recorder yields the CPU to the loops it records", os.nice(cfg.nice))
    static = {
        "vehicle": load_vehicle(config_dir),
        "bounds": load_bounds(config_dir),
        "config_files": {p.stem: p.read_text() for p in sorted(config_dir.glob("*.toml"))},
    }
    bus_cfg = load_bus_config(config_dir, node="recorder")
    offset = ports.port_offset(args.port_offset)
    if offset:  # a hand-run recorder beside a moved stack: bus.toml's endpoints moved, not
        # those the environment gives (`up` gives its own recorder its moved endpoints so)
        moved = ports.shifted(bus_cfg, offset)
        bus_cfg = bus_cfg.with_endpoints(
            listen=bus_cfg.listen if os.environ.get(LISTEN_ENV) else moved.listen,
            connect=bus_cfg.connect if os.environ.get(CONNECT_ENV) else moved.connect,
        )
    if args.bus_connect:
        bus_cfg = bus_cfg.with_endpoints(connect=tuple(args.bus_connect.split(",")))
    out_dir = None if args.no_file else Path(args.out or cfg.out_dir)
    if out_dir is not None and os.environ.get(RUN_AS_ENV):
        run_as(os.environ[RUN_AS_ENV], out_dir)
    opening = BusOpening(bus_cfg, Codec(*keys.RECORDER), poll_s=BUS_POLL_S)
    from recorder.node import Recorder  # (Rerun and Arrow: imported while the bus opens)
    from recorder.segments import RecorderWriteError

    try:
        bus = opening.result()
    except Exception as exc:  # zenoh.ZError: e.g. another recorder listens there
        if "Address already in use" not in str(exc):
            raise
        print(
            f"tandem-gcs record: the recorder's endpoint {', '.join(bus_cfg.listen)} is in use "
            "(a stack's recorder runs there? a second one needs TANDEM_BUS_LISTEN set to a "
            "free endpoint)",
            file=sys.stderr,
        )
        return EXIT_PORT_TAKEN
    recorder = Recorder(
        bus,
        static,
        cfg,
        out_dir,
        name=args.name,
        connect_url=args.connect,
        host_dir=os.environ.get(HOST_DIR_ENV) or None,
    )
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    try:
        recorder.start()
    except RecorderWriteError as exc:
        recorder._fail(str(exc))  # (logs it on stderr)
        time.sleep(0.2)  # let the STATUSTEXT leave
        bus.close()
        return EXIT_WRITE_ERROR
    subscription = bus.subscribe(None, recorder.on_message)
    writer = threading.Thread(target=recorder.run, name="recorder-writer")
    writer.start()
    while not stopping.wait(0.2) and writer.is_alive():
        pass
    subscription.close()  # first: nothing arrives after the writer's final drain
    recorder.stop()
    writer.join()
    line = recorder.report()
    print(line, file=sys.stderr, flush=True)
    recorder.publish_text(mav.MAV_SEVERITY_INFO, line)
    recorder.publish_drops()
    bus.close()  # (with a router, its close_linger lets the last frames leave)
    if recorder.error is not None:
        print(f"tandem-gcs record: write error: {recorder.error}", file=sys.stderr, flush=True)
        return EXIT_WRITE_ERROR
    return EXIT_OK if recorder.count_in == recorder.count_logged else EXIT_NOT_ALL_LOGGED


if __name__ == "__main__":
    raise SystemExit(main())
