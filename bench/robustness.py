"""Robustness tables (issues 10 and 21): the default controller flying plants that differ from
its model.

Each case is a fresh lockstep stack (tandem-sim + tandem-fc, real processes on private ports)
whose sim.toml alone is changed ([plant] factors, [disturbances], the motor lag); the
controller keeps config/vehicle.toml. Every flight is ``tandem-gcs fly ... --json``: blended
spiral and figure-eight (30 s) and a 30 s hover at the start point (a CSV of two timed
waypoints). Figures are the flight summary's, measured on the simulator's truth samples:
``rmse_clipped_last10_m`` (last 10 s, against the x-clipped reference) and
``mean_offset_last10_m`` (norm of the mean error over the last 10 s). Then the paper headline
from the 1 m step (no blend), MPC against clipped LQR, default and ``--preset paper``.

``--cascade`` flies issue 21's table instead (the cases nobody tuned for: the 1 m step start
with inertia and motor-lag errors, blended mismatch, gusts of 0.05-0.5 N over three seeds,
steady wind plus gusts), and ``--preset held`` flies any table with the 5 Hz rotor speeds held
(sim and fc), the stack before the inner loop. Every row also reports the safety set of the
flight (ground/safety.py: min quad separation, cable clearance and tension, max tilt, min
payload drop, on every simulator state) and whether limits.toml's safety limits held (``safe``).

Prints a table and ends with one JSON line: ``cases`` (name, result, broke, limit,
rmse_last10_m, mean_offset_m, within_target, band_excess_deg, safety, safe) and
``all_within_target`` / ``all_safe``. The flights are judged as ``fly --preset`` judges them
(limits.toml): the default on the safety set and its tracking (its largest alpha/beta excess
past the paper's bands is reported, ``band_excess_deg``), ``--preset`` paper / held also on
the paper's bands.

Usage: python bench/robustness.py [--only NAME,...] [--extra] [--cascade] [--preset NAME]
                                  [--figure docs/robustness.png]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.sil import Node, gcs, make_config_dir, wait_heard  # noqa: E402

MM = 1e-3
START_TIMEOUT_S = 180.0  # s, for the fresh fc to be heard (its model loads first; a cold
#                           bytecode cache at load 13-22 took over 60 s)
TRAJECTORIES = ("spiral", "figure8", "hover")


@dataclass(frozen=True)
class Case:
    """One plant/disturbance row: sim.toml edits and the target per trajectory."""

    name: str
    sim_edits: tuple[tuple[str, str], ...]  # (regex, replacement) on sim.toml
    rmse_max_m: float | None  # spiral and figure-eight target (None: not flown)
    offset_max_m: float | None  # hover target (None: not flown)
    trajectories: tuple[str, ...] | None = None  # flown (None: those with a target)
    step: bool = False  # the paper's 1 m step start (no blend) instead of the 5 s blend-in


def _sim_edit(key: str, value: str) -> tuple[str, str]:
    """A sim.toml edit: the line ``key = ...`` (a number or an array) becomes ``key = value``."""
    if value.startswith("["):
        return rf"^{key} = \[[^\]]*\]", f"{key} = {value}"
    return rf"^{key} = [^\s#]+", f"{key} = {value}"


CASES = (
    Case("nominal", (), 2.5 * MM, 0.5 * MM),
    Case("payload_mass x0.8", (_sim_edit("payload_mass", "0.8"),), 10 * MM, 2 * MM),
    Case("payload_mass x1.2", (_sim_edit("payload_mass", "1.2"),), 10 * MM, 2 * MM),
    Case("payload_mass x1.3", (_sim_edit("payload_mass", "1.3"),), 10 * MM, 2 * MM),
    Case("quad_mass x0.9", (_sim_edit("quad_mass", "[0.9, 0.9]"),), 10 * MM, 2 * MM),
    Case("quad_mass x1.1", (_sim_edit("quad_mass", "[1.1, 1.1]"),), 10 * MM, 2 * MM),
    Case("quad_inertia x0.8", (_sim_edit("quad_inertia", "[0.8, 0.8, 0.8]"),), 10 * MM, None),
    Case("quad_inertia x1.2", (_sim_edit("quad_inertia", "[1.2, 1.2, 1.2]"),), 10 * MM, None),
    Case("wind 1 N", (_sim_edit("wind_force_payload_n", "[1.0, 0.0, 0.0]"),), 20 * MM, 2 * MM),
    *(
        Case(
            f"gusts 0.2 N seed {seed}",
            (_sim_edit("gust_force_std_n", "0.2"), _sim_edit("gust_seed", str(seed))),
            50 * MM,
            None,
        )
        for seed in (1, 2, 3)
    ),
    Case("motor lag 20 ms", (_sim_edit("motor_time_constant_s", "0.02"),), 10 * MM, None),
)
#: ``--extra``: rows beyond the issue's table, with the wind row's targets. A lateral wind on
#: the payload needs the cables tilted by F / (m_P g) (4.4 deg for 0.15 N), past bounds.toml's
#: +-2 deg alpha band (limits.toml allows 5 deg more).
EXTRA_CASES = (
    Case(
        "wind 0.15 N along y",
        (_sim_edit("wind_force_payload_n", "[0.0, 0.15, 0.0]"),),
        20 * MM,
        2 * MM,
    ),
)


def _gusts(std_n: str, seed: int) -> tuple[tuple[str, str], ...]:
    return _sim_edit("gust_force_std_n", std_n), _sim_edit("gust_seed", str(seed))


_STEP, _BLENDED = ("spiral",), ("spiral", "figure8")
#: ``--cascade``: issue 21's table (targets of the cascaded default; the 50 Hz truth)
CASCADE_CASES = (
    Case("nominal step", (), 2.5 * MM, None, _STEP, step=True),
    Case("nominal", (), 2.5 * MM, None, _BLENDED),
    *(
        Case(
            f"step quad_inertia {name}",
            (_sim_edit("quad_inertia", value),),
            10 * MM,
            None,
            _STEP,
            step=True,
        )  # fmt: skip
        for name, value in (
            ("x0.7", "[0.7, 0.7, 0.7]"),
            ("x1.2", "[1.2, 1.2, 1.2]"),
            ("x1.3", "[1.3, 1.3, 1.3]"),
            ("roll/pitch x1.2", "[1.2, 1.2, 1.0]"),
        )
    ),
    Case(
        "quad_inertia x1.3",
        (_sim_edit("quad_inertia", "[1.3, 1.3, 1.3]"),),
        10 * MM,
        None,
        _BLENDED,
    ),  # fmt: skip
    Case(
        "quad_inertia [1.3, 0.75, 1.0]",
        (_sim_edit("quad_inertia", "[1.3, 0.75, 1.0]"),),
        10 * MM,
        None,
        _BLENDED,
    ),  # fmt: skip
    Case(
        "quad_mass [1.15, 0.9]", (_sim_edit("quad_mass", "[1.15, 0.9]"),), 10 * MM, None, _BLENDED
    ),  # fmt: skip
    *(
        Case(
            f"{'step ' if step else ''}motor lag {ms} ms",
            (_sim_edit("motor_time_constant_s", str(ms / 1000)),),
            10 * MM,
            None,
            _STEP,
            step=step,
        )  # fmt: skip
        for ms in (40, 60)
        for step in (True, False)
    ),
    *(
        Case(f"gusts {std} N seed {seed}", _gusts(std, seed), target * MM, None, _STEP)
        for std, target in (("0.05", 10), ("0.1", 20), ("0.2", 50), ("0.5", 150))
        for seed in (1, 2, 3)
    ),
    *(
        Case(
            f"wind 1 N + gusts 0.2 N seed {seed}",
            (_sim_edit("wind_force_payload_n", "[1.0, 0.0, 0.0]"), *_gusts("0.2", seed)),
            60 * MM,
            None,
            _STEP,
        )  # fmt: skip
        for seed in (1, 2, 3)
    ),
)


def fly_case(
    case: Case,
    trajectory: str,
    work: Path,
    fc_args=(),
    fly_args=(),
    preset: str | None = None,
    sensors: str = "truth",
) -> dict:
    """One flight on a fresh stack (sim and fc with ``preset``, if given); the summary dict
    (plus ``exit_code``)."""
    edits = {"sim.toml": list(case.sim_edits)} if case.sim_edits else {}
    cfg = make_config_dir(work, sensors=sensors, **edits)
    logs = work / "logs"
    logs.mkdir()
    preset_args = ("--preset", preset) if preset else ()
    sim = Node("sim", ["tandem-sim", "--config", str(cfg), *preset_args], logs)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg), *preset_args, *fc_args], logs)
    try:
        if not wait_heard(cfg, timeout=START_TIMEOUT_S):  # fly fails fast on a stack not up yet
            return {"result": "no summary", "exit_code": None, "stderr": "sim or fc not heard"}
        if trajectory == "hover":
            path = work / "hover.csv"
            path.write_text("t,x,y,z\n0,0,0,0\n30,0,0,0\n")
            argv = ["fly", "csv", str(path), *fly_args]
        else:
            argv = ["fly", trajectory, *(("--no-blend",) if case.step else ()), *fly_args]
        argv += ["--json", "--timeout", str(START_TIMEOUT_S), *preset_args]
        result = gcs(cfg, *argv, timeout=600.0)
        lines = [ln for ln in result.stdout.splitlines() if ln.strip()]
        summary = json.loads(lines[-1]) if lines else {"result": "no summary"}
        summary["exit_code"] = result.returncode
        if not lines:
            summary["stderr"] = result.stderr[-2000:]
        return summary
    finally:
        fc.stop()
        sim.stop()


SAFETY_KINDS = ("separation", "clearance", "tension", "payload_below", "tilt")  # limits.BROKE_KINDS


def row(case: Case, trajectory: str, summary: dict) -> dict:
    """The JSON case row and whether it met the issue's target: completed within its limits
    (as ``fly`` judged it) and the figure within the case's target; ``safe``: it did not
    diverge and broke no limit of the safety set."""
    rmse = summary.get("rmse_clipped_last10_m")
    offset = summary.get("mean_offset_last10_m")
    completed = summary.get("result") == "completed"
    if trajectory == "hover":
        ok = completed and offset is not None and offset <= case.offset_max_m
    else:
        ok = completed and rmse is not None and rmse <= case.rmse_max_m
    mv = summary.get("max_violation") or {}
    return {
        "name": f"{case.name} / {trajectory}",
        "result": summary.get("result"),
        "broke": summary.get("broke"),
        "band_excess_deg": max(mv.get("alpha_deg") or 0.0, mv.get("beta_deg") or 0.0),
        "safety": summary.get("safety"),
        "safe": summary.get("result") in ("completed", "degraded")
        and summary.get("broke") not in SAFETY_KINDS,
        "rmse_last10_m": rmse,
        "mean_offset_m": offset,
        "within_target": bool(ok),
        "target_m": case.offset_max_m if trajectory == "hover" else case.rmse_max_m,
        "limit": summary.get("limit"),
        "wall_s": summary.get("wall_s"),
        **({"stderr": summary["stderr"]} if "stderr" in summary else {}),
    }


def _safety_text(safety: dict | None) -> str:
    """The row's safety set: min separation, clearance, tension, max tilt ('' without one)."""
    if not safety or safety.get("min_quad_separation_m") is None:
        return ""
    return (
        f"sep {safety['min_quad_separation_m']:.2f} m "
        f"clr {safety['min_cable_clearance_m']:.2f} m "
        f"T {safety['min_cable_tension_n']:.2f} N "
        f"tilt {safety['max_tilt_deg']:4.1f} deg"
    )


def headline(work: Path) -> list[dict]:
    """The 1 m step start of the spiral (no blend): MPC against clipped LQR, with the default
    controller and with ``--preset paper`` (the paper's constraints only, unchanged)."""
    nominal = CASES[0]
    out = []
    for preset in (None, "paper"):
        for controller in ("mpc", "lqr"):
            d = work / f"headline-{preset or 'default'}-{controller}"
            d.mkdir()
            s = fly_case(
                nominal, "spiral", d, fly_args=("--no-blend", "--controller", controller),
                preset=preset,
            )  # fmt: skip
            out.append(
                {
                    "name": f"1 m step, {preset or 'default'} preset, {controller}",
                    "result": s.get("result"),
                    "rmse_last10_m": s.get("rmse_clipped_last10_m"),
                    "diverged_at_s": s.get("diverged_at_s"),
                }
            )
    return out


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        (trajs, key)
        for trajs, key in ((("spiral", "figure8"), "rmse_last10_m"), (("hover",), "mean_offset_m"))
        if any(r["name"].split(" / ")[1] in trajs for r in rows)
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(13, 6), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1][: len(panels)]})  # fmt: skip
    for ax, (trajs, key) in zip(axes[0], panels, strict=True):
        sel = [r for r in rows if r["name"].split(" / ")[1] in trajs]
        names = [r["name"] for r in sel]
        values = [(r[key] or float("nan")) * 1e3 for r in sel]
        colors = ["tab:green" if r["within_target"] else "tab:red" for r in sel]
        y = range(len(sel))
        ax.barh(list(y), [min(v, 100.0) for v in values], color=colors)
        ax.scatter([(r["target_m"] or 0) * 1e3 for r in sel], list(y), marker="|", s=200,
                   color="k", label="target", zorder=3)  # fmt: skip
        for i, (v, r) in enumerate(zip(values, sel, strict=True)):
            text = f"{v:.1f}" if r["result"] == "completed" else f"{r['result']}"
            text += f" ({r['broke']})" if r.get("broke") else ""
            text += "" if r.get("safe", True) else ", safety set broken"
            ax.text(min(v, 100.0) if v == v else 0.0, i, " " + text, va="center", fontsize=7)
        ax.set_yticks(list(y), names, fontsize=7)
        ax.invert_yaxis()
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(0, 150)
        ax.set_xlabel(("last-10-s RMSE" if key == "rmse_last10_m" else "mean offset")
                      + " on the 50 Hz truth, mm (bars capped at 100)")  # fmt: skip
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("tandem default controller (model = vehicle.toml) flying changed plants, lockstep"
                 " (green: within target)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help="comma-separated case names (default: all)")
    p.add_argument("--figure", help="write the figure (PNG) here")
    p.add_argument("--no-headline", action="store_true", help="skip the paper-preset headline")
    p.add_argument("--extra", action="store_true", help="also the rows beyond the issue's table")
    p.add_argument("--cascade", action="store_true", help="issue 21's table instead")
    p.add_argument("--preset", help="sim and fc preset, e.g. held (5 Hz rotor speeds held)")
    p.add_argument(
        "--sensors",
        choices=("truth", "simulated"),
        default="truth",
        help="what the fc flies on (timing.toml sensors; default truth, as the tables were"
        " measured; simulated: the sensor models through its EKF, issue 22)",
    )
    args = p.parse_args(argv)
    cases = CASCADE_CASES if args.cascade else CASES + (EXTRA_CASES if args.extra else ())
    if args.only:
        wanted = set(args.only.split(","))
        cases = tuple(c for c in CASES + EXTRA_CASES + CASCADE_CASES if c.name in wanted)
    root = Path(tempfile.mkdtemp(prefix="tandem-robustness-"))
    rows = []
    try:
        for i, case in enumerate(cases):
            flown = case.trajectories or [
                t
                for t in TRAJECTORIES
                if (case.offset_max_m if t == "hover" else case.rmse_max_m) is not None
            ]
            for trajectory in flown:
                work = root / f"{i}-{trajectory}"
                work.mkdir()
                t0 = time.monotonic()
                summary = fly_case(case, trajectory, work, preset=args.preset, sensors=args.sensors)
                r = row(case, trajectory, summary)
                r["wall_s"] = round(time.monotonic() - t0, 1)
                rows.append(r)
                rm, off = r["rmse_last10_m"], r["mean_offset_m"]
                print(
                    f"{r['name']:42s} {str(r['result']):9s} {r['broke'] or '':9s} "
                    f"rmse {'-' if rm is None else f'{rm * 1e3:9.2f}'} mm  "
                    f"offset {'-' if off is None else f'{off * 1e3:8.2f}'} mm  "
                    f"target {r['target_m'] * 1e3:5.1f} mm  "
                    f"{'ok' if r['within_target'] else 'MISSED'}"
                    f"{'' if r['safe'] else ' UNSAFE'}  band+ {r['band_excess_deg']:4.1f} deg"
                    f"  {_safety_text(r['safety'])}  ({r['wall_s']} s)",
                    flush=True,
                )
        head = [] if args.no_headline else headline(root)
        for h in head:
            rm = h["rmse_last10_m"]
            print(
                f"{h['name']:36s} {str(h['result']):10s} "
                + (f"rmse {rm * 1e3:.2f} mm" if rm is not None else "")
                + (f"diverged at {h['diverged_at_s']:.2f} s" if h["diverged_at_s"] else ""),
                flush=True,
            )
        if args.figure:
            figure(rows, Path(args.figure))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(
        json.dumps(
            {
                "cases": rows,
                "all_within_target": all(r["within_target"] for r in rows),
                "all_safe": all(r["safe"] for r in rows),
                "preset": args.preset,
                "sensors": args.sensors,
                "paper_headline": head,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
