"""Bus configuration: ``config/bus.toml`` loaded into :class:`BusConfig`.

Mesh without a router: every node role has a well-known listen endpoint in
``[nodes]``; a node listens on its own and connects to all the others
(``load_bus_config(node="simulator")``). Zenoh retries connections in the
background, so the processes may start in any order. A process that is not a
node (a one-shot CLI, a test) listens nowhere and connects to every node.

Precedence, lowest first: ``[nodes]``-derived endpoints, explicit ``listen`` /
``connect`` in the TOML, the environment (``TANDEM_BUS_LISTEN``,
``TANDEM_BUS_CONNECT``: comma-separated, empty = none), then
:meth:`BusConfig.with_endpoints` (command line). Security: ``TANDEM_BUS_SECURITY=on|off``
overrides ``[security] enabled`` (an explicit choice: a bus with security off warns at
start), ``TANDEM_KEYRING`` / ``TANDEM_SECURITY_STATE`` move the ring and its state.
"""

from __future__ import annotations

import dataclasses
import os
import random
import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from common.config import ConfigError, config_path, load_config, param
from messages import keys
from messages.dialect import MESSAGE_NAMES
from messages.keyring import ROUTER, check_tls, ensure_keyring, ensure_tls, load_keyring
from messages.keys import NodeId
from messages.roles import RoleTable, role_members

NODE_ROLES = ("simulator", "flight", "ground", "recorder")
LISTEN_ENV = "TANDEM_BUS_LISTEN"
CONNECT_ENV = "TANDEM_BUS_CONNECT"
KEYRING_ENV = "TANDEM_KEYRING"
STATE_ENV = "TANDEM_SECURITY_STATE"
SECURITY_ENV = "TANDEM_BUS_SECURITY"  # "on" / "off": overrides [security] enabled (explicitly)
NODE_IDENTITIES = {
    "simulator": keys.SIMULATOR,
    "flight": keys.FLIGHT_CONTROLLER,
    "ground": keys.GROUND_STATION,
    "recorder": keys.RECORDER,
}


@dataclass(frozen=True)
class NodeEndpoints:
    """Well-known listen endpoint of each node role (Zenoh locators)."""

    simulator: str = param(doc="tandem-sim listens here")
    flight: str = param(doc="tandem-fc listens here")
    ground: str = param(doc="tandem-gcs listens here")
    recorder: str = param(doc="the telemetry recorder listens here")


@dataclass(frozen=True)
class RoleRule:
    """One row of the role table: these message kinds only from these roles."""

    messages: tuple[str, ...] = param(doc="message names (or HEARTBEAT/GCS: a GCS heartbeat)")
    senders: tuple[str, ...] = param(doc="roles allowed to send them (simulator, flight, ...)")


@dataclass(frozen=True)
class ReaderRule:
    """One row of the readers table: these message kinds reach only these roles."""

    messages: tuple[str, ...] = param(doc="message names")
    readers: tuple[str, ...] = param(doc="roles that receive them (simulator, flight, ...)")


@dataclass(frozen=True)
class SecurityConfig:
    """Frame signing, replay windows, the role table and the Zenoh transport's TLS."""

    enabled: bool = param(doc="sign and verify every frame (false: warns at every start)")
    keyring: str = param(doc="key ring directory (relative: to the config dir; $TANDEM_KEYRING)")
    state: str = param(
        doc="replay windows and link timestamps (relative: to the config dir; "
        "$TANDEM_SECURITY_STATE)"
    )
    max_new_stream_lag_s: float = param(
        units="s", gt=0.0, doc="a new stream's first timestamp may lag the local clock this much"
    )
    max_future_s: float = param(
        units="s",
        gt=0.0,
        doc="a frame's timestamp may lead the local clock this much (more: dropped, 'future')",
    )
    report_interval_s: float = param(
        units="s", gt=0.0, doc="at most one STATUSTEXT about dropped frames per interval"
    )
    zenoh_tls: bool = param(
        doc="Zenoh links are mutual TLS with the ring's certificates, puts admitted per key owner"
    )
    ground_stations: tuple[tuple[int, int], ...] = param(
        ge=0, le=255, doc="(sysid, compid) of the identities in role 'ground'"
    )
    roles: tuple[RoleRule, ...] = param(doc="the role table (kinds not listed: any role)")
    readers: tuple[ReaderRule, ...] = param(
        doc="the readers table: these kinds reach only these roles (not listed: every role)"
    )

    def withheld(self, identity: tuple[int, int]) -> frozenset[str]:
        """The message names the readers table keeps from ``identity``."""
        members = role_members(self.ground_stations)
        mine = {role for role, ids in members.items() if tuple(identity) in ids}
        return frozenset(
            name for rule in self.readers if not mine & set(rule.readers) for name in rule.messages
        )


@dataclass(frozen=True)
class BusConfig:
    """Zenoh session and fault-injection settings of one process."""

    mode: Literal["peer", "client"] = param(doc="Zenoh session mode")
    listen: tuple[str, ...] = param(doc="endpoints to listen on (empty: derived from nodes)")
    connect: tuple[str, ...] = param(doc="endpoints to connect to (empty: derived from nodes)")
    multicast_scouting: bool = param(doc="Zenoh multicast scouting (off: explicit only)")
    router: str = param(doc="optional Zenoh router endpoint, added to connect ('' = none)")
    express: bool = param(doc="send each frame at once instead of batching (lower latency)")
    close_linger: float = param(
        units="s", ge=0.0, doc="wait before closing so a router link's transmit queue drains"
    )
    queue_size: int = param(units="frames", ge=1, doc="default capacity of Bus.queue")
    drop_fraction: float = param(
        ge=0.0, le=1.0, doc="fault injection: fraction of OUTGOING frames dropped"
    )
    drop_seed: int = param(ge=0, doc="seed of the fault-injection random generator")
    drop_names: tuple[str, ...] = param(doc="drop only these message names (empty: all)")
    nodes: NodeEndpoints = param(doc="well-known endpoints of the node roles")
    security: SecurityConfig = param(doc="signing, replay windows, roles")

    @property
    def keyring_path(self) -> Path:
        return Path(self.security.keyring)

    @property
    def state_path(self) -> Path:
        return Path(self.security.state)

    @property
    def links_queue(self) -> bool:
        """Whether this config's links may queue a frame after its put returned: a client
        session, or a router configured (its link uses Zenoh's default transport; a router
        reached through ``connect`` shows in the session, :meth:`Bus.links_may_queue`)."""
        return bool(self.router) or self.mode == "client"

    def for_node(self, role: str | None) -> BusConfig:
        """Endpoints for node ``role`` (listen on its own, connect to the others).

        ``role=None``: listen nowhere, connect to every node. Explicit ``listen`` /
        ``connect`` values are kept.
        """
        own = _node_endpoint(self.nodes, role) if role is not None else None
        others = tuple(getattr(self.nodes, r) for r in NODE_ROLES if getattr(self.nodes, r) != own)
        return dataclasses.replace(
            self,
            listen=self.listen or ((own,) if own else ()),
            connect=self.connect or others,
        )

    def with_endpoints(
        self, listen: tuple[str, ...] | None = None, connect: tuple[str, ...] | None = None
    ) -> BusConfig:
        """A copy with ``listen`` and/or ``connect`` replaced (None: keep)."""
        return dataclasses.replace(
            self,
            listen=self.listen if listen is None else tuple(listen),
            connect=self.connect if connect is None else tuple(connect),
        )

    def with_reader(self, role: str) -> BusConfig:
        """A copy whose readers table gives every withheld kind to ``role`` too (tandem-sim and
        tandem-fc give the truth to the fc when it flies on it: timing.toml sensors = "truth")."""
        rows = tuple(
            dataclasses.replace(r, readers=tuple(dict.fromkeys((*r.readers, role))))
            for r in self.security.readers
        )
        return dataclasses.replace(self, security=dataclasses.replace(self.security, readers=rows))

    def with_faults(
        self, drop_fraction: float, drop_seed: int = 0, drop_names: tuple[str, ...] = ()
    ) -> BusConfig:
        """A copy with outgoing-frame fault injection set."""
        if not 0.0 <= drop_fraction <= 1.0:
            raise ValueError(f"drop_fraction must be in [0, 1], got {drop_fraction}")
        return dataclasses.replace(
            self, drop_fraction=drop_fraction, drop_seed=drop_seed, drop_names=tuple(drop_names)
        )


def _node_endpoint(nodes: NodeEndpoints, role: str) -> str:
    if role not in NODE_ROLES:
        raise ValueError(f"unknown node role {role!r} (known: {', '.join(NODE_ROLES)})")
    return getattr(nodes, role)


def _env_endpoints(env: Mapping[str, str], name: str) -> tuple[str, ...] | None:
    if name not in env:
        return None
    return tuple(e.strip() for e in env[name].split(",") if e.strip())


def load_bus_config(
    config_dir: str | Path | None = None,
    node: str | None = None,
    env: Mapping[str, str] | None = None,
    verify_keyring: bool = True,
) -> BusConfig:
    """Load ``bus.toml`` and resolve the endpoints of node role ``node`` (see module doc).

    With security on (and ``verify_keyring``) the key ring is checked now: a missing
    ring, a malformed key or a key file readable by others is a ConfigError at start.
    """
    cfg = _load_unverified(config_dir, node, env)
    if cfg.security.enabled and verify_keyring:
        load_keyring(cfg.keyring_path)
        if cfg.security.zenoh_tls and node is not None:
            check_tls(cfg.keyring_path, NODE_IDENTITIES[node])
    return cfg


def _load_unverified(
    config_dir: str | Path | None, node: str | None, env: Mapping[str, str] | None
) -> BusConfig:
    path = config_path(config_dir, "bus.toml")
    directory = path.parent
    cfg = load_config(path, BusConfig)
    try:
        cfg = cfg.for_node(node)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    env = os.environ if env is None else env
    cfg = cfg.with_endpoints(
        listen=_env_endpoints(env, LISTEN_ENV), connect=_env_endpoints(env, CONNECT_ENV)
    )
    sec = cfg.security
    enabled = sec.enabled
    if SECURITY_ENV in env:
        if env[SECURITY_ENV] not in ("on", "off"):
            raise ConfigError(f"{SECURITY_ENV}={env[SECURITY_ENV]!r}: must be 'on' or 'off'")
        enabled = env[SECURITY_ENV] == "on"
    sec = dataclasses.replace(
        sec,
        enabled=enabled,
        keyring=str(directory / env.get(KEYRING_ENV, sec.keyring)),
        state=str(directory / env.get(STATE_ENV, sec.state)),
    )
    try:
        role_table(sec)
    except ValueError as exc:
        raise ConfigError(f"{path}: security.roles: {exc}") from None
    for rule in sec.readers:
        bad = sorted(set(rule.readers) - set(role_members(())))
        unknown = sorted(set(rule.messages) - MESSAGE_NAMES)
        if bad:
            raise ConfigError(f"{path}: security.readers: unknown roles {bad}")
        if unknown:
            raise ConfigError(f"{path}: security.readers: unknown message names {unknown}")
    return dataclasses.replace(cfg, security=sec)


def ensure_local_keyring(
    config_dir: str | Path | None = None, env: Mapping[str, str] | None = None
) -> tuple[Path, list[NodeId]]:
    """Create the key ring of ``bus.toml`` with a key for every identity of the role
    table, if missing (what ``tandem-gcs up``/``demo`` do on first start); returns
    (key ring path, identities whose key was created now). Nothing is done with
    security off."""
    cfg = _load_unverified(config_dir, None, env)
    if not cfg.security.enabled:
        return cfg.keyring_path, []
    identities = node_identities(cfg.security)
    created = ensure_keyring(cfg.keyring_path, identities)
    load_keyring(cfg.keyring_path)
    if cfg.security.zenoh_tls:
        ensure_tls(cfg.keyring_path, [*identities, ROUTER])
    return cfg.keyring_path, created


def role_table(sec: SecurityConfig) -> RoleTable:
    """The :class:`~messages.roles.RoleTable` of ``sec``."""
    kinds: dict[str, list[str]] = {}
    for rule in sec.roles:
        for name in rule.messages:
            kinds.setdefault(name, []).extend(rule.senders)
    return RoleTable(kinds, role_members(sec.ground_stations))


def node_identities(sec: SecurityConfig) -> list[NodeId]:
    """Every identity of the role table (the keys a complete local ring holds)."""
    return sorted(role_table(sec).identities)


EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
LISTEN_PORT_FLOOR = 20000  # above the stack's default ports (7447-7554, 14540-18570)
HANDED_OUT_KEPT_S = 120.0  # a port handed out is not handed out again by this process so soon
_handed_out: dict[int, float] = {}  # port -> monotonic s it was handed out


def free_local_ports(n: int) -> list[int]:
    """``n`` distinct loopback ports free a moment ago for both TCP and UDP (bound, then
    released), drawn below the kernel's ephemeral range: a port the kernel hands out with
    ``bind(0)`` may be taken by another process's outgoing connection before its node binds it
    (seen in CI: "Address already in use" on a Zenoh listener), one from below the range
    cannot. A port handed out is not handed out again by this process for
    :data:`HANDED_OUT_KEPT_S`: two calls never give the same one while the first caller's
    node has still to bind it."""
    try:
        ephemeral_low = int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        ephemeral_low = 32768
    pool = range(LISTEN_PORT_FLOOR, ephemeral_low - 1000)  # room for a --port-offset
    rng = random.SystemRandom()
    now = time.monotonic()
    for old in [p for p, at in _handed_out.items() if now - at > HANDED_OUT_KEPT_S]:
        del _handed_out[old]
    ports: list[int] = []
    for _ in range(200 * n):
        port = rng.choice(pool) if len(pool) > 100 else _kernel_port()
        if port not in _handed_out and _bindable(port):  # (this call's ports are in it too)
            ports.append(port)
            _handed_out[port] = now
            if len(ports) == n:
                return ports
    raise OSError(f"no {n} free loopback ports found")


def _bindable(port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def _kernel_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_local_endpoint() -> str:
    """A loopback TCP endpoint on a currently free port (for tests and local launchers)."""
    return f"tcp/127.0.0.1:{free_local_ports(1)[0]}"
