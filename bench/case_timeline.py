"""Where a warm campaign case's time goes (issue 27): the cases of bench/campaign_rate.py's
matrix flown one after another on one warm stack in this process, each case's wall time split
into its parts: collecting the last flight's file, writing the case's config, the fc reset, the
simulator's and the fc's LOAD_CASE, waiting for the parked state, the mission upload, the
recorder's announcement, the start commands, the flight itself, its end (the wait for the
flight's last frames) and the summary.

    python bench/case_timeline.py [--cases 6] [--duration 30] [--preset paper]

The parts are timed by wrapping the functions that do them (this bench only); the first case
(the stack's start) is left out of the means. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import ground.campaign.flight as cfl  # noqa: E402
import ground.campaign.run as crun  # noqa: E402
import ground.flight as gfl  # noqa: E402
from bench.campaign_rate import matrix  # noqa: E402
from common.config import default_config_dir  # noqa: E402
from ground.campaign.config import config_texts  # noqa: E402
from ground.campaign.runner import _task  # noqa: E402
from ground.campaign.spec import load_campaign  # noqa: E402

PARTS: dict[str, float] = defaultdict(float)  # part -> wall s, this case


def timed(owner, name: str, part: str) -> None:
    """Replace ``owner.name`` by a wrapper adding its wall time to PARTS[part]."""
    fn = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            PARTS[part] += time.perf_counter() - t0

    setattr(owner, name, wrapper)


def instrument() -> None:
    timed(crun.WarmStack, "collect", "collect file")
    timed(cfl, "reset_fc", "fc reset")
    timed(cfl, "wait_parked", "wait parked")
    timed(gfl, "_checked_mission", "mission build")
    timed(gfl, "_upload", "mission upload")
    timed(gfl, "_announce_flight", "announce")
    timed(gfl, "_start", "start commands")
    timed(gfl, "_follow", "flight")
    timed(gfl, "flight_summary", "summary")
    timed(gfl.FlightEnd, "wait", "end (last frames)")
    load = cfl.load_case

    def load_case(session, node, timeout_s):
        t0 = time.perf_counter()
        try:
            return load(session, node, timeout_s)
        finally:
            PARTS[f"load {node}"] += time.perf_counter() - t0

    cfl.load_case = load_case


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=6)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--preset", default="paper")
    args = p.parse_args()
    instrument()
    config = default_config_dir()
    rows = []
    with tempfile.TemporaryDirectory(prefix="tandem-timeline-") as tmp:
        root = Path(tmp)
        path = root / "m.toml"
        path.write_text(matrix("timeline", args.cases, args.duration, args.preset))
        campaign = load_campaign(path, config)
        base = config_texts(config)
        try:
            for case in campaign.cases:
                task = _task(campaign, case, base, root, None, False, True)
                PARTS.clear()
                row = crun.run_case(task)["row"]
                parts = {k: round(v, 4) for k, v in PARTS.items()}
                parts["case"] = round(row["case_wall_s"], 4)
                parts["rest"] = round(2 * parts["case"] - sum(parts.values()), 4)
                rows.append(parts)
                print(f"{row['case_id']} {row['result']} {row.get('stack')}: {json.dumps(parts)}")
        finally:
            crun.retire_warm_stack()
    later = rows[1:] or rows
    means = {k: round(sum(r.get(k, 0.0) for r in later) / len(later), 4) for k in later[0]}
    means["overhead"] = round(means["case"] - means.get("flight", 0.0), 4)
    print(json.dumps({"date": time.strftime("%Y-%m-%d"), "cases": len(later), "mean_s": means}))


if __name__ == "__main__":
    main()
