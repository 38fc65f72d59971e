"""``tandem-gcs report``: the flight summary and the paper's figures, from a recording alone.

The flight is rebuilt from the raw rows (:mod:`ground.rrd_reader`) by the rule ``fly`` applies
live (:class:`ground.summary.FlightWindow`, fed the rows after the ground's flight
announcement in arrival order, plus MISSION ticks arriving within ``LISTEN_AFTER_END_S`` of wall time
after the end, as ``fly`` listens that long) and summarized by the same function
(:func:`ground.summary.flight_summary`), so it gives the numbers of ``fly --json``; ``wall_s``
is measured from the announcement here, so it differs a little. Tracking metrics come from the
recorded truth samples and the verdict from ``config/limits.toml``, as in ``fly``; a file the
recorder rebuilt after dying is ``interrupted``. The simulated plant (TANDEM_PLANT) is printed
beside the controller's model.

Figures (PNG, ``FIG_SIZE_IN`` at ``FIG_DPI``), after the paper: ``path3d`` (Figs. 2/3/11/12),
``rotors_quad1`` (Fig. 4), ``cable_angles`` (Figs. 5/6), ``payload_position`` (Figs. 7/8),
``euler`` (Figs. 9/10).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from matplotlib.figure import Figure

from common.bounds import StateBounds
from ground.flight_result import FlightSummary
from ground.limits import TrackingLimits, load_limits
from ground.rrd_reader import Recording, read_recording
from ground.summary import (
    LISTEN_AFTER_END_S,
    FlightSamples,
    FlightWindow,
    TickRow,
    TruthTrack,
    flight_samples,
    flight_summary,
    summary_table,
)
from messages import keys
from messages.dialect import mavlink as mav
from messages.state import cable_angles, euler_zyx, sim_state_columns
from messages.statustext import StatustextAssembler
from messages.vocabulary import Mode

FIG_SIZE_IN = (10.0, 6.0)
FIG_DPI = 100
FIGURES = ("path3d", "rotors_quad1", "cable_angles", "payload_position", "euler")
BOUND_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}


class ReportError(Exception):
    """The recording holds no announced flight (or is not one of the recorder's)."""


@dataclass
class FlightData:
    """One flight read back: the summary and per-tick arrays (world z up, SI, degrees where _deg)."""

    info: dict  # trajectory, controller, duration_s, blend_s
    summary: FlightSummary
    samples: FlightSamples
    t: np.ndarray  # (n,) s since the mission start
    payload: np.ndarray  # (n, 3) m
    ref: np.ndarray  # (n, 3) m
    quad_pos: np.ndarray  # (n, 2, 3) m
    rotor: np.ndarray  # (n, 8) rad/s
    tension: np.ndarray  # (n, 2) N
    alpha_deg: np.ndarray  # (n, 2)
    beta_deg: np.ndarray  # (n, 2)
    euler_deg: np.ndarray  # (n, 2, 3) phi, theta, psi
    bounds: StateBounds
    rotor_limits: tuple[float, float]  # rad/s
    plant: dict  # the simulator's TANDEM_PLANT (what it integrated), {} if not recorded
    model: dict  # the controller's model: the recorded vehicle.toml parameters

    @property
    def label(self) -> str:
        return f"{self.summary.controller.upper()} {self.info['trajectory']}"


def _texts(rec: Recording, after_seq: int) -> list[tuple[int, int, str]]:
    """(seq, compid, text) of every reassembled STATUSTEXT after ``after_seq``."""
    out = []
    assembler = StatustextAssembler()
    rows = []
    for name, table in rec.messages.items():
        sysid, compid, kind = name.split("/")
        if kind == "STATUSTEXT":
            rows += [
                (int(table.seq[i]), (int(sysid), int(compid)), table.row(i))
                for i in range(len(table))
            ]
    for seq, sender, row in sorted(rows, key=lambda r: r[0]):
        msg = mav.MAVLink_statustext_message(
            int(row["severity"]), row["text"].encode(), int(row["id"]), int(row["chunk_seq"])
        )
        text = assembler.add(msg, sender)
        if text is not None and seq > after_seq:
            out.append((seq, sender[1], text))
    return out


def _tick_row(cf: dict, i: int) -> TickRow:
    return TickRow(
        time_usec=int(cf["time_usec"][i]),
        mode=int(cf["mode"][i]),
        controller=int(cf["controller"][i]),
        qp_status=int(cf["qp_status"][i]),
        ref_pos=np.asarray(cf["ref_pos"][i], float),
        solve_time=float(cf["solve_time"][i]),
        latency=float(cf["latency"][i]),
        missed_deadlines=int(cf["missed_deadlines"][i]),
    )


def _tick_period_s(window: FlightWindow) -> float:
    """The control period as the flight's ticks show it (0.2 s with fewer than two)."""
    times = sorted(t.time_usec for t in window.ticks)
    return float(np.median(np.diff(times))) * 1e-6 if len(times) > 1 else 0.2


def _truth(rec: Recording) -> TruthTrack:
    """The recording's TANDEM_TRUTH_SAMPLES rows as a TruthTrack (empty if it has none)."""
    track = TruthTrack()
    table = rec.table(keys.SIMULATOR, "TANDEM_TRUTH_SAMPLES")
    names = ("time_usec", "period_us", "count", "payload_pos", "cable_angles")
    for i in range(len(table)):
        track.add(SimpleNamespace(**{n: table.fields[n][i] for n in names}))
    return track


def load_flight(path: str | Path, limits: TrackingLimits | None = None) -> FlightData:
    """The announced flight of a recording, rebuilt as ``fly`` builds it live (truth
    samples and the verdict against ``limits`` included); a recording the recorder had to
    rebuild after dying (``static/recording`` end = "recovered") is ``interrupted``."""
    rec = read_recording(path)
    if "flight" not in rec.static or "bounds" not in rec.static:
        raise ReportError(f"{path}: no announced flight in this recording")
    info = {
        k: rec.static["flight"][k] for k in ("trajectory", "controller", "duration_s", "blend_s")
    }
    info = {k: (str(v) if isinstance(v, str) else float(v)) for k, v in info.items()}
    after = int(rec.static["flight"]["announced_seq"])
    bounds = StateBounds(**{k: float(v) for k, v in rec.static["bounds"].items()})
    vehicle = rec.static.get("vehicle", {})
    states = rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE")
    status = rec.table(keys.FLIGHT_CONTROLLER, "TANDEM_CONTROLLER_STATUS")
    sf, cf = states.fields, status.fields

    # the flight by the rule fly applies live, fed in arrival (seq) order
    window = FlightWindow()
    events = [(int(s), 0, i) for i, s in enumerate(states.seq) if s > after]
    events += [(int(s), 1, i) for i, s in enumerate(status.seq) if s > after]
    end_wall = None
    last_seq = after
    for seq, kind, i in sorted(events):
        if kind == 0:
            if window.on_state(int(sf["time_usec"][i]), int(sf["sim_status"][i])):
                end_wall = states.wall_ns[i]
                break
        else:
            ended = window.on_tick(_tick_row(cf, i))
            if ended:
                end_wall = status.wall_ns[i]
                break
            last_seq = seq if cf["mode"][i] == Mode.MISSION else last_seq
    if end_wall is not None:  # late ticks, as fly listens for them
        for i in range(len(status)):
            if (
                status.seq[i] > last_seq
                and status.wall_ns[i] <= end_wall + LISTEN_AFTER_END_S * 1e9
            ):
                window.on_tick(_tick_row(cf, i))
    if end_wall is None and not window.ticks:
        raise ReportError(f"{path}: the announced flight never started")
    state_row = {int(us): i for i, us in enumerate(sf["time_usec"])}  # the last wins, as in fly
    # every state heard since the announcement, as fly keeps them (the ticks join theirs; the
    # safety set takes all of the flight's)
    heard_rows = [j for j in state_row.values() if states.seq[j] > after]
    heard = sim_state_columns(lambda name: [sf[name][j] for j in heard_rows], len(heard_rows))
    reason = None
    for _, _, text in _texts(rec, after):
        if text.startswith("DIVERGED"):
            reason = text.split(": ", 1)[-1]
    ann_wall = min(
        (t.wall_ns[k] for t in rec.messages.values() for k in range(len(t)) if t.seq[k] == after),
        default=None,
    )
    summary = flight_summary(
        window,
        heard,
        reason=reason,
        trajectory=info["trajectory"],
        controller=info["controller"],
        duration_s=info["duration_s"],
        bounds=bounds,
        wall_s=(end_wall - ann_wall) * 1e-9 if end_wall is not None and ann_wall else None,
        recording=str(Path(path)),
        truth=_truth(rec),
        limits=limits,
        period_s=_tick_period_s(window),
        interrupted=(
            "recording cut" if rec.static.get("recording", {}).get("end") == "recovered" else None
        ),
    )
    samples, used_us = flight_samples(window, heard)
    rows = [state_row[us] for us in used_us]
    n = len(samples)
    quad_pos = np.asarray(samples.quad_pos).reshape(n, 2, 3)
    payload = np.asarray(samples.payload_pos).reshape(n, 3)
    alpha, beta = cable_angles(quad_pos, payload) if n else (np.zeros((0, 2)),) * 2
    quat = np.asarray(sf["quad_q"])[rows].reshape(n, 2, 4) if n else np.zeros((0, 2, 4))
    return FlightData(
        info=info,
        summary=summary,
        samples=samples,
        t=np.asarray(samples.t_s),
        payload=payload,
        ref=np.asarray(samples.ref_pos).reshape(n, 3),
        quad_pos=quad_pos,
        rotor=np.asarray(samples.rotor_speed).reshape(n, 8),
        tension=np.asarray(sf["cable_tension"])[rows].reshape(n, 2) if n else np.zeros((0, 2)),
        alpha_deg=np.degrees(alpha),
        beta_deg=np.degrees(beta),
        euler_deg=np.degrees(euler_zyx(quat)),
        bounds=bounds,
        rotor_limits=(
            float(vehicle.get("rotor_speed_min", 0.0)),
            float(vehicle.get("rotor_speed_max", 700.0)),
        ),
        plant=dict(rec.static.get("plant", {})),
        model=dict(vehicle),
    )


PLANT_VS_MODEL = (
    # (label, plant field, model field(s), index in the plant's array or None)
    ("quad 1 mass kg", "quad_mass", "quad_mass", 0),
    ("quad 2 mass kg", "quad_mass", "quad_mass", 1),
    ("payload mass kg", "payload_mass", "payload_mass", None),
    ("inertia xx kg m^2", "inertia", "inertia_xx", 0),
    ("inertia yy kg m^2", "inertia", "inertia_yy", 1),
    ("inertia zz kg m^2", "inertia", "inertia_zz", 2),
    ("cable length m", "cable_length", "cable_length", None),
    ("k_F N/(rad/s)^2", "thrust_coefficient", "thrust_coefficient", None),
    ("k_M N/(rad/s)^2", "horizontal_coefficient", "horizontal_coefficient", None),
)


def plant_vs_model(d: FlightData) -> list[str]:
    """Lines "name  plant  model  ratio" (plant = what the simulator integrated, model = the
    controller's vehicle.toml), then the plant's motor lag and disturbances."""
    if not d.plant:
        return ["plant: not in this recording (no TANDEM_PLANT heard)"]
    lines = [f"{'':<20} {'plant (sim)':>12} {'model (fc)':>12} {'ratio':>7}"]
    for label, pk, mk, idx in PLANT_VS_MODEL:
        pv, mv = d.plant.get(pk), d.model.get(mk)
        if pv is None or mv is None:
            continue
        pv = np.ravel(np.asarray(pv, float))
        pv = float(pv[idx] if idx is not None and pv.size > idx else pv[0])
        mv = float(np.ravel(np.asarray(mv, float))[0])
        ratio = pv / mv if mv else float("nan")
        lines.append(f"{label:<20} {pv:>12.5g} {mv:>12.5g} {ratio:>7.3f}")
    p = {k: np.round(np.asarray(v, float), 6).tolist() for k, v in d.plant.items()}
    lines.append(
        f"plant disturbances: motor lag {p.get('motor_time_constant')} s, wind on payload "
        f"{p.get('wind_payload')} N, on quads {p.get('wind_quad')} N, gusts std "
        f"{p.get('gust_std')} N tau {p.get('gust_time_constant')} s seed {p.get('gust_seed')}"
    )
    return lines


# ------------------------------------------------------------------ axes (shared with compare)
def ax_path3d(ax, d: FlightData) -> None:
    ax.plot(*d.ref.T, color="tab:gray", linestyle="--", label="reference")
    ax.plot(*d.payload.T, color="tab:blue", label="payload")
    if len(d.payload):
        ax.scatter(*d.payload[0], color="tab:green", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{d.label}: payload path")
    ax.legend(loc="upper left", fontsize=8)


def ax_rotors(ax, d: FlightData, quad: int = 0) -> None:
    for r in range(4):
        ax.plot(d.t, d.rotor[:, 4 * quad + r], label=f"rotor {r + 1}")
    for limit in d.rotor_limits:
        ax.axhline(limit, **BOUND_STYLE)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rotor speed (rad/s)")
    ax.set_title(
        f"{d.label}: quad {quad + 1} rotor speeds, limits {d.rotor_limits[0]:g}..{d.rotor_limits[1]:g}"
    )
    ax.legend(fontsize=8, loc="lower right")


def ax_alpha(ax, d: FlightData, cable: int) -> None:
    ax.plot(d.t, d.alpha_deg[:, cable], color="tab:blue")
    ax.axhline(d.bounds.alpha_min_deg, **BOUND_STYLE)
    ax.axhline(d.bounds.alpha_max_deg, **BOUND_STYLE)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"alpha {cable + 1} (deg)")
    ax.set_title(f"{d.label}: cable {cable + 1} alpha")


def ax_beta(ax, d: FlightData, cable: int) -> None:
    sign = 1.0 if cable == 0 else -1.0  # beta2 lives near -45 deg
    ax.plot(d.t, d.beta_deg[:, cable], color="tab:orange")
    ax.axhline(sign * d.bounds.beta_abs_min_deg, **BOUND_STYLE)
    ax.axhline(sign * d.bounds.beta_abs_max_deg, **BOUND_STYLE)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"beta {cable + 1} (deg)")
    ax.set_title(f"{d.label}: cable {cable + 1} beta")


def ax_position(ax, d: FlightData, axis: int) -> None:
    name = "xyz"[axis]
    ax.plot(d.t, d.ref[:, axis], color="tab:gray", linestyle="--", label="reference")
    ax.plot(d.t, d.payload[:, axis], color="tab:blue", label="payload")
    if axis == 0:
        ax.axhline(
            d.bounds.payload_x_min_m, **BOUND_STYLE, label=f"x >= {d.bounds.payload_x_min_m:g}"
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{name}_P (m)")
    ax.set_title(f"{d.label}: payload {name}")
    ax.legend(fontsize=8, loc="best")


def ax_euler(ax, d: FlightData, quad: int) -> None:
    for k, name in enumerate(("phi", "theta", "psi")):
        ax.plot(d.t, d.euler_deg[:, quad, k], label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("angle (deg)")
    ax.set_title(f"{d.label}: quad {quad + 1} Euler angles (ZYX)")
    ax.legend(fontsize=8, loc="best")


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=FIG_DPI)
    return path


def write_figures(d: FlightData, out_dir: str | Path) -> dict[str, Path]:
    """The five PNGs of ``FIGURES`` in ``out_dir``; {name: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    fig = Figure(figsize=FIG_SIZE_IN)
    ax_path3d(fig.add_subplot(projection="3d"), d)
    paths["path3d"] = _save(fig, out / "path3d.png")
    fig = Figure(figsize=FIG_SIZE_IN)
    ax_rotors(fig.subplots(), d, 0)
    paths["rotors_quad1"] = _save(fig, out / "rotors_quad1.png")
    fig = Figure(figsize=FIG_SIZE_IN)
    axes = fig.subplots(2, 2)
    for c in range(2):
        ax_alpha(axes[0, c], d, c)
        ax_beta(axes[1, c], d, c)
    paths["cable_angles"] = _save(fig, out / "cable_angles.png")
    fig = Figure(figsize=FIG_SIZE_IN)
    axes = fig.subplots(3, 1, sharex=True)
    for k in range(3):
        ax_position(axes[k], d, k)
    paths["payload_position"] = _save(fig, out / "payload_position.png")
    fig = Figure(figsize=FIG_SIZE_IN)
    axes = fig.subplots(2, 1, sharex=True)
    for q in range(2):
        ax_euler(axes[q], d, q)
    paths["euler"] = _save(fig, out / "euler.png")
    return paths


def run_report(args) -> int:
    """``tandem-gcs report FILE.rrd [--out DIR] [--json]``: exit 0 for a completed flight, 1
    for diverged / degraded / interrupted, 2 on a bad file."""
    path = Path(args.file)
    if not path.is_file():
        print(f"tandem-gcs: error: no such file {path}", file=sys.stderr)
        return 2
    try:
        d = load_flight(
            path, load_limits(getattr(args, "config", None), getattr(args, "preset", None))
        )
    except (ReportError, ValueError, OSError, RuntimeError) as exc:  # rerun: RuntimeError
        print(f"tandem-gcs: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else path.with_suffix("")
    figures = write_figures(d, out)
    print(d.summary.to_json() if args.json else summary_table(d.summary))
    for line in plant_vs_model(d):  # on stderr with --json: stdout stays one JSON line
        print(line, file=sys.stderr if args.json else sys.stdout)
    print(f"figures: {', '.join(str(p) for p in figures.values())}", file=sys.stderr)
    return 0 if d.summary.succeeded else 1
