"""A command's ground session on the stack it names: the stack probed first (is it there, is
it this key ring's: :mod:`ground.stack_probe`), then a :class:`~ground.flight.Session` on
its endpoints (moved by the port offset, or ``--connect``'s)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ground import stack_probe
from ground.flight import NoLink, Session, TextHandler
from ground.texts import TextPrinter
from messages import keys, ports
from messages.config import load_bus_config
from messages.keyring import tls_files

LABELS = {
    "sim": "tandem-sim",
    "fc": "tandem-fc",
    "recorder": "the recorder",
    "gcs": "tandem-gcs up",
}


@dataclass(frozen=True)
class Target:
    """The stack a command talks to: ``config`` directory (None: the project's), ``connect``
    (Zenoh endpoints, comma-separated, replacing bus.toml's), ``port_offset`` (None:
    ``$TANDEM_PORT_OFFSET`` or 0), ``drop`` / ``drop_seed`` (simulated link loss, tests)."""

    config: str | None = None
    connect: str | None = None
    port_offset: int | None = None
    drop: float = 0.0
    drop_seed: int = 0

    @property
    def endpoints(self) -> tuple[str, ...] | None:
        return tuple(self.connect.split(",")) if self.connect else None


def stack_probes(
    target: Target, identity=keys.GROUND_STATION
) -> dict[str, stack_probe.Probe] | None:
    """:func:`ground.stack_probe.probe_stack` of the stack ``target`` names (None: its
    endpoints are not the nodes' own, e.g. ``--connect``)."""
    cfg = load_bus_config(target.config, verify_keyring=False)
    offset = ports.port_offset(target.port_offset)
    endpoints = stack_probe.node_endpoints(cfg, offset, target.endpoints)
    if endpoints is None:
        return None
    ring = Path(cfg.keyring_path)
    tls = cfg.security.enabled and cfg.security.zenoh_tls and tls_files(ring, identity)[1].is_file()
    return stack_probe.probe_stack(endpoints, ring if tls else None, identity)


def require_stack(target: Target, probes, need: tuple[str, ...], waits: bool = False) -> None:
    """NoLink (exit 3) at once, saying what to do, when no node of the stack listens and no
    ``up`` runs, a node presents another key ring's certificate (or refuses this ring's), or
    a node in ``need`` does not listen while no ``up`` runs (one that does may be starting
    it). ``waits``: the command waits for nodes to come (ping): only mismatches are raised."""
    if probes is None:
        return
    offset = ports.port_offset(target.port_offset)
    closed = [p for p in probes.values() if p.state == "closed"]
    if len(closed) == len(probes) and not waits:
        where = ", ".join(f"{p.endpoint} ({LABELS[p.node]})" for p in closed)
        moved = f" --port-offset {offset}" if offset else ""
        hint = "" if offset else " (a stack started with --port-offset N: give it here too)"
        raise NoLink(
            f"no stack here: nothing listens on {where}: start one with "
            f"`tandem-gcs up{moved}`{hint}"
        )
    ring = load_bus_config(target.config, verify_keyring=False).keyring_path
    for p in sorted(probes.values(), key=lambda p: p.node != "fc"):
        if p.state == "tls":
            raise NoLink(
                f"key ring mismatch: {LABELS[p.node]} on {p.endpoint}: {p.why}. {p.fix} "
                f"(this command's key ring: {ring})"
            )
    starting = probes["gcs"].state == "up"  # an `up` runs: its nodes may be starting
    for name in () if waits or starting else need:
        p = probes[name]
        if p.state != "up":
            others = [q.node for q in probes.values() if q.state == "up"]
            raise NoLink(
                f"tandem-{name} is not running here: {p.why} (these answer: "
                f"{', '.join(others) or 'none'}); `tandem-gcs up` starts a whole stack"
            )


def open_session(
    target: Target,
    heartbeat: bool = True,
    on_text: TextHandler | None = None,
    identity=keys.GROUND_STATION,
    listen=None,
    need: tuple[str, ...] | None = ("fc",),
    wait_peers: bool = True,
) -> Session:
    """The ground session on ``target``'s stack, as ``identity`` (the ground station's unless
    a command listens as another node), listening on ``listen`` (None: bus.toml's / the
    environment's). A :class:`~ground.texts.TextPrinter` without a link as ``on_text`` gets
    the session's. The nodes in ``need`` are probed first (:func:`require_stack`; None: not
    probed, a stack still starting)."""
    if need is not None:
        require_stack(target, stack_probes(target, identity), need)
    connect = target.endpoints
    offset = ports.port_offset(target.port_offset)
    if connect is None and offset:
        cfg = load_bus_config(target.config, verify_keyring=False)
        connect = ports.shifted(cfg, offset).connect
    s = Session(
        target.config,
        connect=connect,
        drop=target.drop,
        drop_seed=target.drop_seed,
        heartbeat=heartbeat,
        on_text=on_text,
        identity=identity,
        listen=listen,
        wait_peers=wait_peers,
    )
    if isinstance(on_text, TextPrinter) and on_text.link is None:
        on_text.link = s.link
    return s
