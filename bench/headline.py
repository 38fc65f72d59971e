"""The README's headline figures and docs/paper/comparison.md, regenerated from the current
default and dated, by one command.

1. ``tandem-gcs demo`` (the project's config, a fresh working folder): its printed summary
   replaces the README's "Typical output" block, between the ``<!-- headline:demo -->``
   markers, with the date it was flown.
2. ``tandem-gcs compare --out docs/paper``: the four MPC / LQR flights, the table, figures
   and summaries (compare dates the file itself).

    python bench/headline.py [--skip-compare]

``TANDEM_PORT_OFFSET`` moves both commands' stacks (stacks side by side). Lockstep flights:
the figures do not depend on the load, only the wall and solve times do.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
README = ROOT / "README.md"
START, END = "<!-- headline:demo -->", "<!-- /headline:demo -->"


def demo_block(summary_text: str, flown: str) -> str:
    """The README's block for a demo's printed summary (``recording`` relative to where the
    demo ran, as a user sees it) flown on ``flown`` (YYYY-MM-DD)."""
    lines = [ln.rstrip() for ln in summary_text.strip().splitlines()]
    lines = [re.sub(r"^(recording\s+)\S*/(recordings/)", r"\1\2", ln) for ln in lines]
    return (
        f"{START}\n```\n" + "\n".join(lines) + "\n```\n\n"
        f"(Flown {flown} by `python bench/headline.py`, the fc on the simulator's truth as "
        "shipped; the wall and solve times depend on the load.)\n" + END
    )


def replace_block(readme: str, block: str) -> str:
    """``readme`` with the text between the headline markers (markers included) replaced by
    ``block``; ValueError when the markers are not there once each."""
    if readme.count(START) != 1 or readme.count(END) != 1:
        raise ValueError(f"README.md needs {START} and {END} once each")
    head, rest = readme.split(START)
    return head + block + rest.split(END)[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-compare", action="store_true", help="the README's demo block only")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="tandem-headline-") as work:
        demo = subprocess.run(
            [str(BIN / "tandem-gcs"), "demo"],
            cwd=work,
            capture_output=True,
            text=True,
            timeout=600,
        )
        if demo.returncode != 0:
            print(f"headline: demo exited {demo.returncode}:\n{demo.stderr}", file=sys.stderr)
            return 1
        flown = time.strftime("%Y-%m-%d", time.gmtime())
        README.write_text(replace_block(README.read_text(), demo_block(demo.stdout, flown)))
        print(f"headline: README.md demo block, flown {flown}:\n{demo.stdout}", file=sys.stderr)
        if args.skip_compare:
            return 0
        out = ROOT / "docs" / "paper"
        compare = subprocess.run(
            [str(BIN / "tandem-gcs"), "compare", "--out", str(out)], cwd=work, timeout=1800
        )
    if compare.returncode != 0:
        print(f"headline: compare exited {compare.returncode}: see {out / 'logs'}", file=sys.stderr)
        return 1
    shutil.rmtree(out / "logs", ignore_errors=True)  # the nodes' logs of flights that went well
    return 0


if __name__ == "__main__":
    sys.exit(main())
