"""``tandem-recorder`` (``tandem-gcs record`` runs it): record every tandem message to a Rerun
file per flight; SIGINT/SIGTERM flush and close. Exit 0 when every message was logged, 1 when
some were dropped, 2 on a config error, 3 when its bus endpoint is taken, 4 on a write error."""

from __future__ import annotations

import argparse
import sys

from common.config import ConfigError
from common.process_exit import exit_now
from messages.ports import PORT_OFFSET_ENV, PortOffsetError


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
        from recorder.node import run_record

        exit_now(run_record(args))  # files merged and closed: no module teardown (~0.5 s)
    except ConfigError as exc:
        print(f"tandem-recorder: config error: {exc}", file=sys.stderr)
        return 2
    except PortOffsetError as exc:
        print(f"tandem-recorder: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
