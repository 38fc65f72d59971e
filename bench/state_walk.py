"""How one simulator state walks through tandem-fc's shell (not a test; issue 23's measure).

``python bench/state_walk.py``: a FlightNode on the in-memory bus, fed on the truth, armed in
HOLD; the simulator's session publishes parked states, and for one of them (one 5 Hz control
tick) the profiler counts:

- ``entries_into_node``: how many times control enters flight/node.py from another file while
  the state is handled (a thin shell is entered once, by its loop);
- ``reference_calls``: the reference's calls from outside it, with the instants each asks for
  (each instant once is the rule);
- the functions of flight/node.py that ran, in order of first call.

One JSON line at the end.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common.vehicle import load_vehicle  # noqa: E402
from flight.run import build_flight_node  # noqa: E402
from messages import keys  # noqa: E402
from messages.dialect import mavlink as mav  # noqa: E402
from messages.memory_bus import MemoryNetwork  # noqa: E402
from messages.state import encode_bodies  # noqa: E402
from messages.vocabulary import SimStatus  # noqa: E402
from sim.config import load_sim_config  # noqa: E402
from sim.plant import Plant  # noqa: E402

NODE_FILE = str(ROOT / "flight" / "node.py")
REFERENCE_FILE = str(ROOT / "flight" / "reference.py")


def walk() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "config"
        shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
        net = MemoryNetwork()
        node = build_flight_node(cfg, net.bus(*keys.FLIGHT_CONTROLLER))
        sim, gcs = net.bus(*keys.SIMULATOR), net.bus(*keys.GROUND_STATION)
        state = Plant(load_vehicle(), load_sim_config()).state()
        tick_us = round(node.timing.control_period_s * 1e6)  # the next 5 Hz tick

        def publish(t_us: int) -> None:
            sim.publish(encode_bodies(state, t_us, 0, SimStatus.WAITING))

        publish(0)
        node.handle_pending()
        gcs.publish(
            mav.MAVLink_command_long_message(
                *keys.FLIGHT_CONTROLLER, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
        )
        node.handle_pending()
        assert node.commander.armed, "the fc did not arm on the parked state"
        publish(0)
        node.handle_pending()  # the first armed tick (warm-up: solver, caches)

        entries: list[str] = []
        node_calls: list[str] = []
        samples: list[str] = []

        def profile(frame, event, _arg) -> None:
            if event != "call":
                return
            code = frame.f_code
            if code.co_filename == NODE_FILE:
                caller = frame.f_back
                if caller is None or caller.f_code.co_filename != NODE_FILE:
                    entries.append(code.co_name)
                if code.co_name not in node_calls:
                    node_calls.append(code.co_name)
            elif code.co_filename == REFERENCE_FILE and frame.f_back is not None:
                if frame.f_back.f_code.co_filename != REFERENCE_FILE and code.co_name == "__call__":
                    t = frame.f_locals.get("t_s")
                    samples.append(
                        f"{getattr(t, 'size', 1)} instant(s) from {t if getattr(t, 'size', 1) == 1 else t[0]:.3f} s"
                    )

        publish(tick_us)
        start = len(net.published)  # what the fc publishes for it
        sys.setprofile(profile)
        try:
            node.handle_pending()
        finally:
            sys.setprofile(None)
        answered = [m.get_type() for _, m in net.published[start:]]
        return {
            "entries_into_node": len(entries),
            "entered_by": entries,
            "reference_calls": samples,
            "node_functions": node_calls,
            "published": answered,
        }


def main() -> int:
    result = walk()
    print(
        f"one state: {result['entries_into_node']} entries into flight/node.py "
        f"({', '.join(result['entered_by'])}), reference calls: {'; '.join(result['reference_calls'])}"
    )
    print(f"node functions: {', '.join(result['node_functions'])}")
    print(f"published: {', '.join(result['published'])}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
