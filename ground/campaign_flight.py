"""The campaign's use of the ground's flight library: a bus session on a case's config, node
liveness, and one flight of a case's trajectory spec (the summary ``fly --json`` prints)."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from ground import cli
from ground.trajectories import Figure8, Hold, Spiral


def open_session(config: Path) -> cli.Session:
    """A ground session on the case's private bus."""
    return cli.Session(argparse.Namespace(config=str(config), connect=None, drop=0.0))


def alive(session: cli.Session, node: str) -> bool:
    return session.link.alive(node)


def fly_case(session: cli.Session, config: Path, spec: dict, wall_timeout_s: float) -> dict:
    """Fly the case's trajectory on the running stack; the flight summary."""
    t = spec["trajectory"]
    kind = t["kind"]
    blend = t.get("blend", 0.0)
    args = argparse.Namespace(
        config=str(config),
        connect=None,
        timeout=cli.CONNECT_TIMEOUT_S,
        trajectory=kind,
        no_blend=blend == 0.0,
        blend=blend or 5.0,
        controller=None,  # the case's controller.toml names it
        wall_timeout=wall_timeout_s,
        x=t.get("x"),
        y=t.get("y"),
        z=t.get("z"),
        speed=t.get("speed"),
    )
    if kind == "spiral":
        traj = Spiral(t["radius"], t["period"], t["climb"], t["duration"])
    elif kind == "figure8":
        traj = Figure8(t["size"], t["period"], t["duration"])
    elif kind == "hover":
        sim = tomllib.loads((config / "sim.toml").read_text())
        args.no_blend = True
        traj = Hold(tuple(sim["initial"]["payload_position_m"]), t["duration"])
    else:
        traj = None  # fly builds the line from where the payload is
    summary, _code = cli.fly(args, session, traj)
    return summary
