"""``tandem-gcs campaign``'s arguments (kept apart from the runner, so that building the CLI's
parser imports neither pyarrow, matplotlib nor the bus)."""

from __future__ import annotations

import argparse
import os

DEFAULT_OUT_ROOT = "campaign_results"
HELP = "fly a scenario matrix, each case in a fresh stack, here in parallel or on a Dask cluster"
EXAMPLES = """examples:
  tandem-gcs campaign campaigns/paper_comparison.toml --dry-run
  tandem-gcs campaign campaigns/paper_comparison.toml --out results/paper --jobs 2
  tandem-gcs campaign campaigns/robustness.toml --scheduler tcp://HOST:8786 --out results/rob
  tandem-gcs campaign --rerun CASE_ID --out results/paper
"""


def usable_cores() -> int:
    """Cores this process may run on (each lockstep stack keeps about one busy)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``campaign``'s arguments on an argparse (sub)parser."""
    p.add_argument("file", nargs="?", help="campaign TOML file (see campaigns/)")
    p.add_argument("--config", help="base config directory (default: the project's config/)")
    p.add_argument("--out", help=f"results directory (default {DEFAULT_OUT_ROOT}/<name>)")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help=f"stacks at once on this machine (default: usable cores, {usable_cores()} here)",
    )
    p.add_argument("--dry-run", action="store_true", help="list the cases and exit")
    p.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786")
    p.add_argument(
        "--store",
        help="with --scheduler: a path every worker shares; recordings and case logs go there "
        "instead of coming back to the caller",
    )
    p.add_argument(
        "--rerun", metavar="CASE_ID", help="re-fly one row of --out's table from the row alone"
    )
    p.add_argument("--no-report", action="store_true", help="write the table only")
    p.add_argument(
        "--stack",
        choices=("warm", "fresh"),
        default="warm",
        help="warm (default): each worker keeps one stack and resets it between the cases it "
        "can take; fresh: a new stack for every case",
    )


def add_subcommand(sub, func) -> argparse.ArgumentParser:
    """Register ``campaign`` on the CLI's subparsers with ``func(args) -> int``."""
    p = sub.add_parser(
        "campaign",
        help=HELP,
        description=HELP,
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=func)
    return p
