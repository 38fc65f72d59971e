"""The campaign's use of the ground's flight library (:mod:`ground.flight`): a bus session on a
case's config, node liveness, and one flight of a case's trajectory spec."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path

from ground.flight import FlightOptions, Session, fly
from ground.trajectories import Figure8, Hold, Spiral, Trajectory


def open_session(config: Path) -> Session:
    """A ground session on the case's private bus."""
    return Session(config)


def alive(session: Session, node: str) -> bool:
    return session.link.alive(node)


def fly_case(
    session: Session,
    config: Path,
    spec: dict,
    wall_timeout_s: float,
    on_progress: Callable[[str], None] | None = None,
) -> dict:
    """Fly the case's trajectory on the running stack (the law its controller.toml names);
    the flight summary (``fly --json``'s)."""
    t = spec["trajectory"]
    kind = t["kind"]
    blend = t.get("blend", 0.0)
    traj: Trajectory | None
    if kind == "spiral":
        traj = Spiral(t["radius"], t["period"], t["climb"], t["duration"])
    elif kind == "figure8":
        traj = Figure8(t["size"], t["period"], t["duration"])
    elif kind == "hover":  # hold the configured start pose (where the simulator parks)
        sim = tomllib.loads((config / "sim.toml").read_text())
        traj = Hold(tuple(sim["initial"]["payload_position_m"]), t["duration"])
    else:
        traj = None  # the library builds the line from where the payload is
    options = FlightOptions(
        trajectory=kind,
        blend_s=None if blend == 0.0 or kind == "hover" else blend,
        controller=None,
        line_to=(t["x"], t["y"], t["z"]) if kind == "line" else None,
        line_speed_m_s=t.get("speed", 0.2),
        wall_timeout_s=wall_timeout_s,
        preset=spec.get("preset"),
    )
    summary, _code = fly(session, traj, options, on_progress=on_progress)
    return summary
