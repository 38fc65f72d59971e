"""Is a stack there, and is it this key ring's? Probes of the nodes' bus endpoints (issue 26).

A Zenoh session connecting to nothing, or to a stack whose TLS certificates are another key
ring's, says nothing: it waits out its timeout (Zenoh 1.x reports refused handshakes only in
its log). Before a command opens its session, :func:`probe` opens a TCP connection to each
node's endpoint (refused: that node does not run here) and, with Zenoh TLS on, a TLS
handshake as this ring's identity: the certificate the node presents must be that node's in
this ring, and the node must take this ring's certificate (it would refuse it at once). Each
probe costs milliseconds; an endpoint that is not a TCP/TLS one is not probed.
"""

from __future__ import annotations

import hashlib
import socket
import ssl
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from messages.config import NODE_ROLES, BusConfig
from messages.keyring import tls_files, tls_name
from messages.keys import FLIGHT_CONTROLLER, GROUND_STATION, RECORDER, SIMULATOR
from messages.ports import shift

CONNECT_TIMEOUT_S = 0.5  # s, TCP connect (loopback answers in microseconds)
REFUSAL_WAIT_S = 0.1  # s, how long a node has to refuse this ring's certificate (loopback: ms)
ANOTHER_RING = (
    "The stack runs with another key ring: give this command the stack's config directory "
    "(--config DIR) or its ring (TANDEM_KEYRING=DIR)"
)
# node name -> (bus.toml [nodes] role, identity); "gcs": the ground endpoint, where a running
# `tandem-gcs up` listens (its watch session): a stack that is starting
NODES = {
    "sim": ("simulator", SIMULATOR),
    "fc": ("flight", FLIGHT_CONTROLLER),
    "recorder": ("recorder", RECORDER),
    "gcs": ("ground", GROUND_STATION),
}


@dataclass(frozen=True)
class Probe:
    """What a node's endpoint answered: ``state`` "up" (it listens, TLS matches),
    "closed" (nothing listens), "tls" (a certificate mismatch), "unreachable" (no answer
    within the timeout, an unknown host); ``why`` says it in words."""

    node: str
    endpoint: str
    state: str
    why: str = ""
    fix: str = ""  # what to do about it


def node_endpoints(cfg: BusConfig, offset: int, connect: tuple[str, ...] | None):
    """{node: endpoint} of sim, fc, recorder and gcs (``up``'s) as a ground session (``cfg``:
    bus.toml for no node) reaches them: bus.toml ``[nodes]`` moved by ``offset``; None when the
    session is given endpoints of its own (``--connect``, ``TANDEM_BUS_CONNECT``, bus.toml
    ``connect``, a router): they cannot be told apart by node."""
    every = {getattr(cfg.nodes, role) for role in NODE_ROLES}
    if connect or cfg.router or set(cfg.connect) != every:
        return None
    return {n: shift(getattr(cfg.nodes, role), offset) for n, (role, _) in NODES.items()}


def _host_port(endpoint: str) -> tuple[str, int] | None:
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.partition("#")[0].rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def fingerprint(der: bytes) -> str:
    """SHA-256 of a DER certificate, first 16 hex digits (enough to tell rings apart)."""
    return hashlib.sha256(der).hexdigest()[:16]


def ring_certificates(keyring: Path) -> dict[str, str]:
    """{fingerprint: identity name ("1-1", ...)} of every identity certificate in ``keyring``."""
    out = {}
    for crt in sorted(Path(keyring).glob("*.crt")):
        try:
            der = ssl.PEM_cert_to_DER_cert(crt.read_text())
        except (OSError, ValueError):
            continue
        out[fingerprint(der)] = crt.stem
    return out


def probe(
    node: str, endpoint: str, keyring: Path | None, me: tuple[int, int], ring: dict[str, str]
) -> Probe:
    """Probe ``node``'s ``endpoint``; with ``keyring`` (Zenoh TLS on) also its certificate,
    as identity ``me`` (``ring``: :func:`ring_certificates` of that key ring)."""
    where = _host_port(endpoint)
    if where is None:
        return Probe(node, endpoint, "up", "not probed (not a TCP endpoint)")
    try:
        sock = socket.create_connection(where, timeout=CONNECT_TIMEOUT_S)
    except ConnectionRefusedError:
        return Probe(node, endpoint, "closed", f"nothing listens on {endpoint}")
    except OSError as exc:
        return Probe(node, endpoint, "unreachable", f"{endpoint}: {exc}")
    with sock:
        if keyring is None:
            return Probe(node, endpoint, "up")
        return _tls_probe(node, endpoint, sock, keyring, me, ring)


def _tls_probe(node, endpoint, sock, keyring: Path, me, ring: dict[str, str]) -> Probe:
    _, crt, key = tls_files(keyring, me)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE  # checked below, by fingerprint: names the mismatch
    ctx.minimum_version = ssl.TLSVersion.TLSv1_3  # the client's handshake ends before the
    # server checks the client's certificate: the node's refusal arrives as an alert after it
    try:
        ctx.load_cert_chain(crt, key)
    except (OSError, ssl.SSLError) as exc:
        return Probe(node, endpoint, "tls", f"this ring's certificate {crt} unusable: {exc}")
    expected = {v: k for k, v in ring.items()}.get(tls_name(NODES[node][1]))
    refusal = ""
    try:
        with ctx.wrap_socket(sock) as tls:
            presented = fingerprint(tls.getpeercert(binary_form=True) or b"")
            if presented != expected:
                why = _foreign_text(node, presented, expected, ring)
                return Probe(node, endpoint, "tls", why, ANOTHER_RING)
            tls.settimeout(REFUSAL_WAIT_S)
            try:
                if tls.recv(1) == b"":
                    refusal = "it closed the link"
            except TimeoutError:
                pass  # it took the certificate and waits for Zenoh's hello
    except ssl.SSLError as exc:  # (the client checks nothing: an alert is the node's refusal)
        refusal = f"TLS alert {exc.reason or exc}"
    except OSError as exc:
        refusal = f"it reset the link ({exc})"
    if not refusal:
        return Probe(node, endpoint, "up")
    return Probe(
        node,
        endpoint,
        "tls",
        f"it refuses this ring's tandem-{tls_name(me)} certificate ({refusal}): the stack's "
        "ring does not hold it",
        "Rotated after the stack started (`tandem-gcs keys rotate`)? Restart the stack "
        "(tandem-gcs up); else give this command the stack's ring (--config DIR, "
        "TANDEM_KEYRING=DIR)",
    )


def _foreign_text(node: str, presented: str, expected: str | None, ring: dict[str, str]) -> str:
    whose = ring.get(presented)
    said = f"tandem-{whose}'s certificate" if whose else "a certificate this ring does not hold"
    mine = (
        f"the ring's tandem-{tls_name(NODES[node][1])} is {expected}"
        if expected
        else (f"the ring holds no tandem-{tls_name(NODES[node][1])} certificate")
    )
    return f"it presents {said} (fingerprint {presented}; {mine})"


def probe_stack(
    endpoints: dict[str, str], keyring: Path | None, me: tuple[int, int]
) -> dict[str, Probe]:
    """:func:`probe` of each node's endpoint, all at once."""
    ring = ring_certificates(keyring) if keyring is not None else {}
    with ThreadPoolExecutor(len(endpoints) or 1) as pool:
        futures = {n: pool.submit(probe, n, e, keyring, me, ring) for n, e in endpoints.items()}
        return {n: f.result() for n, f in futures.items()}
