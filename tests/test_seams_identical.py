"""Lockstep flights give the same bytes as the committed fingerprint (issue 15: "behaviour
stays the same" across refactors, checked now and for good).

Two short lockstep flights through real processes (tandem-sim, tandem-fc run, tandem-gcs fly,
private ports), each in its own stack, both stacks at once: an MPC spiral from the paper's
step start (6 s, 30 ticks) followed by 2 s of the HOLD it ends in (no ground command touches
those), and an LQR spiral blended in (6 s). Every TANDEM_SIM_STATE payload, every
HIL_ACTUATOR_CONTROLS payload and every TANDEM_CONTROLLER_STATUS minus its wall-clock fields
(solve_time, deadline_slack, latency, missed_deadlines, and the failsafe bits a wall-clock
timer raises: STATE_LOST, GCS_LOST) of the window is hashed (SHA-256, in
sim time order) and compared with tests/data/seams_fingerprint.json. The status's solver
outputs (cost, max_slack, the reference and the predicted path: float32 on the wire) are
compared as values, to 1e-5 relative, and its iteration count not at all: on another CPU
the float64 numerics (BLAS kernels, the solver's sums) can differ in the last bits, enough to
move a float32 by an ulp, while every state and command stays bit-identical (seen: the file
written on an Intel Xeon, checked on an AMD EPYC: only the MPC status hash differed).

Both scenarios fly ``--preset held`` (sim and fc): the default MPC with each tick's rotor
speeds held for the whole period, the stack as it was before the inner loop
(flight/inner_loop.py); the bytes are those of that architecture, unchanged by the cascade.

A deliberate behaviour change that alters the bytes updates that file (``python -m
tests.test_seams_identical --write``), with the reason in the commit message. The bytes come
from float64 numerics (numba, BLAS, piqp): another CPU or library build may differ, and the
file records where it was made.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import re
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from messages import keys
from messages.dialect import mavlink as mav
from tests.sil import Node, Tap, gcs, make_config_dir, summary_of

pytestmark = pytest.mark.slow

FINGERPRINT = Path(__file__).parent / "data" / "seams_fingerprint.json"
WALL_CLOCK_FIELDS = ("solve_time", "deadline_slack", "latency", "missed_deadlines")
WALL_CLOCK_FAILSAFES = mav.TANDEM_FAILSAFE_STATE_LOST | mav.TANDEM_FAILSAFE_GCS_LOST
SOLVER_FLOATS = ("cost", "max_slack", "ref_pos", "pred_x", "pred_y", "pred_z")  # as values
SOLVER_PATH = ("iterations",)  # effort, not behaviour: not compared
FLOAT_RTOL, FLOAT_ATOL = 1e-5, 1e-7
SCENARIOS = {
    # name: (tandem-fc run arguments, tandem-gcs fly arguments, traced window in us)
    "mpc_spiral_step_then_hold": ((), ("spiral", "--no-blend", "--duration", "6"), 8_000_000),
    "lqr_spiral_blended": (
        ("--controller", "lqr"),
        ("spiral", "--blend", "5", "--duration", "6"),
        6_000_000,
    ),
}
HELD = ("--preset", "held")  # 5 Hz rotor commands held (timing.toml and controller.toml)
TRACED_MODES = (mav.TANDEM_MODE_MISSION, mav.TANDEM_MODE_HOLD)
FLOWN = ("completed", "degraded")  # the mission ran to its end
TRACED = ["TANDEM_SIM_STATE", "HIL_ACTUATOR_CONTROLS", "TANDEM_CONTROLLER_STATUS"]


def _status_bytes(msg) -> bytes:
    """A TANDEM_CONTROLLER_STATUS without its wall-clock fields, as canonical bytes."""
    fields = {
        name: getattr(msg, name) for name in msg.get_fieldnames() if name not in WALL_CLOCK_FIELDS
    }
    fields["failsafe"] &= ~WALL_CLOCK_FAILSAFES
    return json.dumps(fields, sort_keys=True, default=list).encode()


def trace(tap: Tap, end_us: int) -> dict[str, list[tuple[int, bytes]]]:
    """The mission window's payloads by kind, in sim-time order (re-sent copies once)."""
    states = {
        m.time_usec: m.get_payload()
        for m in tap.of("TANDEM_SIM_STATE")
        if m.sim_status != mav.TANDEM_SIM_STATUS_WAITING and m.time_usec <= end_us
    }
    commands = {
        m.time_usec: m.get_payload()
        for m in tap.of("HIL_ACTUATOR_CONTROLS")
        if m.time_usec < end_us
    }
    status = {
        m.time_usec: _status_bytes(m)
        for m in tap.of("TANDEM_CONTROLLER_STATUS")
        if m.mode in TRACED_MODES and m.time_usec < end_us
    }
    return {
        "TANDEM_SIM_STATE": sorted(states.items()),
        "HIL_ACTUATOR_CONTROLS": sorted(commands.items()),
        "TANDEM_CONTROLLER_STATUS": sorted(status.items()),
    }


def digest(rows: list[tuple[int, bytes]]) -> str:
    h = hashlib.sha256()
    for time_usec, payload in rows:
        h.update(time_usec.to_bytes(8, "little") + len(payload).to_bytes(4, "little") + payload)
    return h.hexdigest()


def fly_scenario(tmp: Path, name: str) -> tuple[dict, dict]:
    """(trace, fly summary) of one scenario in a fresh sim + fc on private ports."""
    fc_args, fly_args, end_us = SCENARIOS[name]
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = make_config_dir(tmp)
    sim = Node("sim", ["tandem-sim", "--config", str(cfg), *HELD], tmp)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg), *HELD, *fc_args], tmp)
    tap = Tap(cfg, [*TRACED, "HEARTBEAT"])
    try:
        for node in (keys.SIMULATOR, keys.FLIGHT_CONTROLLER):
            heard = tap.wait_for(
                lambda n=node: any(
                    (m.get_srcSystem(), m.get_srcComponent()) == tuple(n)
                    for m in tap.of("HEARTBEAT")
                ),
                60,
            )
            assert heard, f"{node} not heard:\n{sim.log()}\n{fc.log()}"
        fly = gcs(cfg, "fly", *fly_args, "--json")
        # 1 = degraded (outside config/limits.toml, e.g. the step start's RMSE), still flown
        assert fly.returncode in (0, 1) and summary_of(fly)["result"] in FLOWN, fly.stderr
        assert tap.wait_for(
            lambda: any(m.time_usec >= end_us for m in tap.of("TANDEM_SIM_STATE")), 30
        )
        time.sleep(0.3)
        return trace(tap, end_us), summary_of(fly)
    finally:
        tap.close()
        assert sim.stop(timeout=30) == 0 and fc.stop(timeout=30) == 0


def fly_all(tmp: Path) -> dict[str, tuple[dict, dict]]:
    """Every scenario, each in its own stack, the stacks side by side."""
    with ThreadPoolExecutor(len(SCENARIOS)) as pool:
        futures = {name: pool.submit(fly_scenario, tmp / name, name) for name in SCENARIOS}
        return {name: f.result() for name, f in futures.items()}


def status_fingerprint(rows: list[tuple[int, bytes]]) -> dict:
    """The status rows as {count, sha256 of the exact fields, floats: one list per row of
    the SOLVER_FLOATS values (9 significant digits; NaN as None)}."""
    exact, floats = [], []
    for time_usec, payload in rows:
        fields = json.loads(payload)
        values = []
        for name in SOLVER_FLOATS:
            value = fields.pop(name)
            values += value if isinstance(value, list) else [value]
        for name in SOLVER_PATH:
            fields.pop(name)
        exact.append((time_usec, json.dumps(fields, sort_keys=True).encode()))
        floats.append([None if math.isnan(v) else float(f"{v:.9g}") for v in values])
    return {"count": len(rows), "sha256": digest(exact), "floats": floats}


def fingerprints(flights: dict[str, tuple[dict, dict]]) -> dict:
    out = {}
    for name, (rows, _) in flights.items():
        out[name] = {kind: {"count": len(r), "sha256": digest(r)} for kind, r in rows.items()}
        out[name]["TANDEM_CONTROLLER_STATUS"] = status_fingerprint(rows["TANDEM_CONTROLLER_STATUS"])
    return out


def floats_agree(got: list[list], expected: list[list]) -> bool:
    """Same shape, NaN (None) where the reference has it, values within FLOAT_RTOL/ATOL."""
    if [len(r) for r in got] != [len(r) for r in expected]:
        return False
    for a, b in zip(got, expected, strict=True):
        for x, y in zip(a, b, strict=True):
            if (x is None) != (y is None):
                return False
            if x is not None and not math.isclose(x, y, rel_tol=FLOAT_RTOL, abs_tol=FLOAT_ATOL):
                return False
    return True


def test_lockstep_flights_match_the_committed_fingerprint(tmp_path):
    expected = json.loads(FINGERPRINT.read_text())["scenarios"]
    flights = fly_all(tmp_path)
    got = fingerprints(flights)
    assert got["mpc_spiral_step_then_hold"]["HIL_ACTUATOR_CONTROLS"]["count"] == 40
    assert got["lqr_spiral_blended"]["HIL_ACTUATOR_CONTROLS"]["count"] == 30
    for name, kinds in expected.items():
        status = kinds["TANDEM_CONTROLLER_STATUS"]
        mine = got[name]["TANDEM_CONTROLLER_STATUS"]
        assert floats_agree(mine.pop("floats"), status.pop("floats")), name
    assert got == expected


def cpu_model() -> str:
    """The CPU's model name as /proc/cpuinfo gives it ("" where it does not)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return ""
    return next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")), "")


def main(argv: list[str]) -> int:
    """``--write``: fly the scenarios and write the fingerprint; ``--dump DIR``: also write
    the raw payloads (hex, one per line) for diffing."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        flights = fly_all(Path(tmp))
        if "--dump" in argv:
            out = Path(argv[argv.index("--dump") + 1])
            out.mkdir(parents=True, exist_ok=True)
            for name, (rows, summary) in flights.items():
                for kind, r in rows.items():
                    lines = [f"{t} {p.hex()}" for t, p in r]
                    (out / f"{name}.{kind}.txt").write_text("\n".join(lines) + "\n")
                (out / f"{name}.summary.json").write_text(json.dumps(summary, indent=1))
        if "--write" in argv:
            doc = {
                "made_on": f"{platform.machine()} {cpu_model()}",
                "python": platform.python_version(),
                "scenarios": fingerprints(flights),
            }
            FINGERPRINT.parent.mkdir(exist_ok=True)
            text = re.sub(  # one line per list of numbers
                r"\[\s+([^][{}]*?)\s+\]",
                lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
                json.dumps(doc, indent=1),
            )
            FINGERPRINT.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
