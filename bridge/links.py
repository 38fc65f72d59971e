"""UDP links of tandem-mavlink, as PX4 SITL has them: each binds a port, sends to a fixed remote
and to every peer that has sent to it. Datagrams are parsed as MAVLink (1 or 2); bytes that do
not parse are counted, never fatal.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

from messages.dialect import mavlink as mav

LOG = logging.getLogger("tandem.mavlink")
PEER_FORGET_S = 60.0  # a peer silent this long no longer gets telemetry


class UdpLink:
    """One UDP socket. ``on_message(msg, link, addr)`` is called on the link's own thread."""

    def __init__(
        self,
        name: str,
        host: str,
        port: int,
        remote: tuple[str, int] | None,
        on_message: Callable,
    ):
        self.name = name
        self.remote = remote
        self.on_message = on_message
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
            with self._lock:
                self.peers[addr] = time.monotonic()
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
                self.received += 1
                self.on_message(msg, self, addr)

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
