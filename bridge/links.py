"""UDP links of tandem-mavlink, as PX4 SITL has them: each binds a port, sends to a fixed remote
and to every peer that has sent it an accepted frame. Datagrams are parsed as MAVLink (1 or 2);
bytes that do not parse are counted, never fatal.

A link may authenticate its senders: with an allowlist only datagrams from its addresses are
parsed; with signing (bridge/udp_signing.py) only frames signed with the link's key are
delivered, and the link signs what it sends. Every dropped frame is counted by reason
(``drops``). The one exception: an unsigned SETUP_SIGNING from a loopback address is delivered
(marked), so a process on this machine can set the key, as PX4 takes it over USB.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from bridge.udp_signing import REASONS, Signer, Verifier
from messages.dialect import mavlink as mav

LOG = logging.getLogger("tandem.mavlink")
PEER_FORGET_S = 60.0  # a peer silent this long no longer gets telemetry


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address) is a loopback address."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


@dataclass(frozen=True)
class Admission:
    """Who a link listens to: ``key`` (32 bytes) = signed frames only, None = any frame;
    ``allow`` = (host, port or None) pairs a datagram must come from, empty = any sender."""

    key: bytes | None = None
    allow: tuple[tuple[str, int | None], ...] = ()
    link_id: int = 0  # signing link id of the frames this link sends

    def allows(self, addr: tuple[str, int]) -> bool:
        return not self.allow or any(
            host == addr[0] and port in (None, addr[1]) for host, port in self.allow
        )


class UdpLink:
    """One UDP socket. ``on_message(msg, link, addr)`` is called on the link's own thread
    (``msg.unsigned_local`` is True for the SETUP_SIGNING exception)."""

    def __init__(
        self,
        name: str,
        host: str,
        port: int,
        remote: tuple[str, int] | None,
        on_message: Callable,
        admission: Admission = Admission(),  # noqa: B008 (frozen)
        sysid: int = 1,
        compid: int = 1,
    ):
        self.name = name
        self.remote = remote
        self.on_message = on_message
        self.admission = admission
        self.verifier = Verifier(admission.key) if admission.key is not None else None
        self._encoder = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signer = (
            Signer(self._encoder, admission.key, admission.link_id)
            if admission.key is not None
            else None
        )
        self._encode_lock = threading.Lock()
        self.drops = dict.fromkeys(REASONS, 0)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: on Linux it would let a second bridge bind the same UDP port
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"{name} link: cannot bind UDP {host}:{port}: {exc}") from None
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.peers: dict[tuple[str, int], float] = {}
        self._parsers: dict[tuple[str, int], mav.MAVLink] = {}
        self.bad_bytes = 0  # datagrams (or parts) that did not parse
        self.received = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"udp-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if not self.admission.allows(addr):
                self.drops["not_allowed"] += 1
                continue
            parser = self._parsers.get(addr)
            if parser is None:
                parser = self._parsers[addr] = mav.MAVLink(None)
                parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises many kinds on garbage
                self.bad_bytes += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.bad_bytes += 1
                    continue
                msg.unsigned_local = False
                if self.verifier is not None:
                    reason = self.verifier.check(msg.get_msgbuf())
                    if reason == "unsigned" and _local_setup_signing(msg, addr):
                        msg.unsigned_local = True
                    elif reason is not None:
                        self.drops[reason] += 1
                        continue
                with self._lock:
                    self.peers[addr] = time.monotonic()
                self.received += 1
                self.on_message(msg, self, addr)

    def encode(self, msg) -> bytes:
        """One frame of ``msg`` from the vehicle, signed on a signing link."""
        with self._encode_lock:
            if self.signer is not None:
                self.signer.before_pack()
            frame = msg.pack(self._encoder)
            self._encoder.seq = (self._encoder.seq + 1) % 256
        return frame

    def rekey(self, key: bytes) -> None:
        """Use ``key`` from now on (SETUP_SIGNING); only on a signing link."""
        if self.signer is None or self.verifier is None:
            raise RuntimeError("rekey: this link does not sign")
        with self._encode_lock:
            self.signer.rekey(key)
        self.verifier.rekey(key)

    @property
    def dropped(self) -> int:
        """Frames dropped by the link's admission (all reasons)."""
        return sum(self.drops.values())

    def send(self, frame: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(frame, addr)
        except OSError as exc:  # e.g. no route in a container: not fatal
            LOG.debug("%s link: send to %s failed: %s", self.name, addr, exc)

    def targets(self) -> list[tuple[str, int]]:
        """The remote and every peer heard within PEER_FORGET_S."""
        now = time.monotonic()
        with self._lock:
            for addr in [a for a, t in self.peers.items() if now - t > PEER_FORGET_S]:
                del self.peers[addr]
                self._parsers.pop(addr, None)
            out = list(self.peers)
        if self.remote is not None and self.remote not in out:
            out.append(self.remote)
        return out

    def broadcast(self, frame: bytes) -> None:
        for addr in self.targets():
            self.send(frame, addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


def _local_setup_signing(msg, addr) -> bool:
    return msg.get_type() == "SETUP_SIGNING" and is_loopback(addr[0])
