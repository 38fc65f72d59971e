"""``tandem-gcs compare``: MPC against LQR on the paper's two trajectories, from real flights.

Each of the four flights runs in a fresh stack (``tandem-gcs up``, started through the
launcher, lockstep): the spiral from the paper's step start (no blend) and the figure-eight
blended in, each flown by :func:`ground.flight.fly` in this process (the summary ``fly --json``
prints). The table comes from those summaries, the figures from their recordings (:func:`ground.report.load_flight`), MPC beside LQR.
Writes ``comparison.md``, ``summaries.json`` and ``<trajectory>_<figure>.png`` in ``--out``;
the recordings stay where the recorder put them (``recordings/`` of the working directory).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

from matplotlib.figure import Figure

from ground import launcher
from ground.flight import Session, fly
from ground.flight_result import FlightSummary, Result
from ground.report import (
    FIG_DPI,
    FlightData,
    ax_alpha,
    ax_beta,
    ax_euler,
    ax_path3d,
    ax_position,
    ax_rotors,
    load_flight,
)
from ground.stack import NodeExited, NodeSilent, wait_heard
from ground.trajectory_spec import TrajectorySpec
from messages import ports
from messages.config import load_bus_config
from messages.dialect import CONTROLLER_IDS

CONTROLLERS = tuple(CONTROLLER_IDS)  # mpc, lqr
BLEND_S = {"spiral": 0.0, "figure8": 5.0}  # step start / blend-in, s
START_TIMEOUT_S = 60.0
PANEL_IN = (6.0, 2.6)  # inches per panel


def fly_in_fresh_stack(
    config_dir: str | None, name: str, controller: str, duration_s: float, log_dir: Path
) -> FlightSummary:
    """Start ``tandem-gcs up`` (no MAVLink bridge: its UDP ports are fixed), wait for every node,
    fly (:func:`ground.flight.fly`), stop the stack; the flight summary. ``TANDEM_PORT_OFFSET``
    moves the stack and this session together."""
    config = ["--config", config_dir] if config_dir else []
    offset = ports.port_offset()
    connect = ports.shifted(load_bus_config(config_dir), offset).connect if offset else None
    with launcher.Stack(log_dir / f"{name}-{controller}") as stack:
        up = ["up", *config, "--controller", controller, "--no-mavlink"]
        stack.start("up", "tandem-gcs", [*up, "--start-timeout", repr(START_TIMEOUT_S)])
        with Session(config_dir, connect=connect) as ground:
            try:  # the nodes are up's children: up's own exit ends the wait
                wait_heard(stack, ground.link.alive, START_TIMEOUT_S, children=("up",))
            except (NodeExited, NodeSilent) as exc:
                raise RuntimeError(f"{name}/{controller}: {exc}") from None
            # the paper's spiral or figure-eight with fly's defaults (1 m, T = 20 s)
            spec = TrajectorySpec.of(name, duration=duration_s, blend=BLEND_S[name])
            summary, _ = fly(ground, spec.build(), spec.options(controller=controller))
        codes = stack.stop(timeout_s=20.0)
    if any(c != 0 for c in codes.values()):
        print(f"warning: {name}/{controller}: stack exit codes {codes}", file=sys.stderr)
    return summary


def _fmt(v, spec=".4f") -> str:
    return "n/a" if v is None else format(v, spec)


def table(summaries: dict[tuple[str, str], FlightSummary]) -> str:
    """The Markdown table controller x trajectory."""
    head = (
        "| trajectory | controller | result | RMSE clipped, last 10 s (m) | RMSE clipped (m) | RMSE raw (m) "
        "| max x violation (m) | max alpha violation (deg) | max beta violation (deg) "
        "| min quad separation (m) | min cable tension (N) | max tilt (deg) "
        "| rotor range (rad/s) | max rotor step (rad/s) | solve p50 / p99 (ms) | ticks |"
    )
    lines = [head, "|" + "---|" * 16]
    for (traj, ctrl), s in summaries.items():
        tr, mv, safe, rotors = s.tracking, s.tracking.max_violation, s.safety, s.rotors
        result = str(s.result)
        if s.result == Result.DIVERGED:
            result = f"diverged at {s.diverged_at_s:.2f} s ({s.reason})"
        elif s.result == Result.DEGRADED:
            result = f"degraded ({s.broke}: {s.limit})"
        lines.append(
            f"| {traj} | {ctrl.upper()} | {result} | {_fmt(tr.rmse_clipped_last10_m)} "
            f"| {_fmt(tr.rmse_clipped_m)} | {_fmt(tr.rmse_m)} | {_fmt(mv.x_m)} "
            f"| {_fmt(mv.alpha_deg, '.3f')} | {_fmt(mv.beta_deg, '.3f')} "
            f"| {_fmt(safe.min_quad_separation_m, '.3f')} "
            f"| {_fmt(safe.min_cable_tension_n, '.3f')} "
            f"| {_fmt(safe.max_tilt_deg, '.1f')} "
            f"| {_fmt(rotors.min_rad_s, '.0f')} .. {_fmt(rotors.max_rad_s, '.0f')} "
            f"| {_fmt(rotors.step_max_rad_s, '.1f')} "
            f"| {_fmt(s.solver.p50_ms, '.2f')} / {_fmt(s.solver.p99_ms, '.2f')} | {s.ticks} |"
        )
    return "\n".join(lines)


def side_by_side(flights: list[FlightData], out: Path, trajectory: str) -> list[Path]:
    """MPC beside LQR for one trajectory: payload position, cable angles, rotors, Euler."""
    panels: dict[str, list[Callable[..., None]]] = {  # name -> a draw(ax, flight) per row
        "payload_position": [lambda ax, d, k=k: ax_position(ax, d, k) for k in range(3)],
        "cable_angles": [
            lambda ax, d: ax_alpha(ax, d, 0),
            lambda ax, d: ax_alpha(ax, d, 1),
            lambda ax, d: ax_beta(ax, d, 0),
            lambda ax, d: ax_beta(ax, d, 1),
        ],
        "rotors_quad1": [lambda ax, d: ax_rotors(ax, d, 0)],
        "euler": [lambda ax, d, q=q: ax_euler(ax, d, q) for q in range(2)],
    }
    paths = []
    for name, rows in panels.items():
        fig = Figure(figsize=(PANEL_IN[0] * len(flights), PANEL_IN[1] * len(rows)))
        axes = fig.subplots(len(rows), len(flights), squeeze=False)
        for c, d in enumerate(flights):
            for r, draw in enumerate(rows):
                draw(axes[r, c], d)
        fig.tight_layout()
        path = out / f"{trajectory}_{name}.png"
        fig.savefig(path, dpi=FIG_DPI)
        paths.append(path)
    fig = Figure(figsize=(PANEL_IN[0] * len(flights), 5.0))
    for c, d in enumerate(flights):
        ax_path3d(fig.add_subplot(1, len(flights), c + 1, projection="3d"), d)
    fig.tight_layout()
    path = out / f"{trajectory}_path3d.png"
    fig.savefig(path, dpi=FIG_DPI)
    paths.append(path)
    return paths


def run_compare(args) -> int:
    """``tandem-gcs compare [--out DIR]``: exit 0 when all four flights ran."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    durations = {"spiral": args.spiral_duration, "figure8": args.figure8_duration}
    summaries, figures = {}, []
    for traj in BLEND_S:
        flights = []
        for ctrl in CONTROLLERS:
            print(f"compare: {traj} / {ctrl} ...", file=sys.stderr, flush=True)
            s = fly_in_fresh_stack(args.config, traj, ctrl, durations[traj], out / "logs")
            summaries[(traj, ctrl)] = s
            if s.recording:
                flights.append(load_flight(s.recording))
        figures += side_by_side(flights, out, traj)
    (out / "summaries.json").write_text(
        json.dumps([s.json_dict() for s in summaries.values()], indent=1, allow_nan=False) + "\n"
    )
    flown = time.strftime("%Y-%m-%d", time.gmtime())
    doc = [
        "# MPC against LQR (tandem-gcs compare)",
        "",
        f"> **Flown {flown}** by `tandem-gcs compare` with "
        + (
            f"the config in `{args.config}`."
            if args.config
            else "the shipped config: the default controller, the robust MPC with the 100 Hz "
            "inner loop ([architecture.md](../architecture.md#robust-default))."
        )
        + " `python bench/headline.py` regenerates this file and the README's demo output "
        "together.",
        "",
        "Lockstep SIL flights, each in a fresh stack: the spiral from the paper's step start "
        f"({durations['spiral']:g} s, reference starts 1 m from the payload) and the figure-eight "
        f"blended in over 5 s ({durations['figure8']:g} s). RMSE 'clipped' is against the reference "
        "with x clipped to the x_P >= -0.5 m bound; violations are the largest excursions beyond "
        "the paper's bounds (x_P >= -0.5 m, 88..92 deg alpha, 40..50 deg |beta|); the safety "
        "set (quad separation, cable tension, tilt) is on every simulator state of the flight.",
        "",
        table(summaries),
        "",
        "## Figures (MPC left, LQR right)",
        "",
    ]
    doc += [f"![{p.stem}]({p.name})" for p in figures]
    doc += [
        "",
        "Recordings: "
        + ", ".join(f"`{Path(s.recording).name}`" for s in summaries.values() if s.recording),
        "",
    ]
    (out / "comparison.md").write_text("\n".join(doc))
    print(f"compare: wrote {out / 'comparison.md'}", file=sys.stderr)
    return 0
