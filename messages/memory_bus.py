"""An in-memory bus for unit tests of the process shells: the interface of
:class:`messages.bus.Bus` (``publish``, ``subscribe``, ``drops``, ``close``) without Zenoh.

Several :class:`MemoryBus` objects on one :class:`MemoryNetwork` talk to each other as the
nodes do over Zenoh: each message is encoded to a real MAVLink frame with its sender's
identity and decoded again for every subscriber (never the same object), on the key
``tandem/<sysid>/<compid>/<NAME>`` (an addressed frame only to its addressee's addressed
subscriptions). Delivery is synchronous, in publication order, on the
publisher's thread; a frame that does not decode is counted in ``drops`` as the real bus
does. No signing and no role table: those are the real bus's and have their own tests.
The real-process tests stay beside these, never replaced by them.
"""

from __future__ import annotations

import collections
import itertools
from collections.abc import Callable

from messages.bus import _check_names
from messages.codec import Codec, DecodeError, frames_of
from messages.dialect import mavlink
from messages.keys import NodeId, key

Callback = Callable[[mavlink.MAVLink_message, str], None]


class MemoryNetwork:
    """What the buses on it share: every subscription of every bus, and a log of each frame
    published (``published``: (key, message) in order, for tests to read)."""

    def __init__(self) -> None:
        self.buses: list[MemoryBus] = []
        self.published: list[tuple[str, mavlink.MAVLink_message]] = []

    def bus(self, sysid: int, compid: int) -> MemoryBus:
        """A bus session with identity (sysid, compid) on this network."""
        b = MemoryBus(self, NodeId(sysid, compid))
        self.buses.append(b)
        return b

    def names_subscribed(self, identity: tuple[int, int]) -> set[str]:
        """The message names the bus of ``identity`` subscribes to (None: every name),
        addressed to it or not."""
        out: set[str] = set()
        for b in self.buses:
            if b.identity == tuple(identity):
                for names, _, _, _ in b._routes.values():
                    out |= {"*"} if names is None else set(names)
        return out

    def _deliver(self, k: str, frame: bytes, to: NodeId | None) -> None:
        for b in list(self.buses):  # the publisher's own session too, as Zenoh's
            if to is None or b.identity == to:
                b._receive(k, frame, to is not None)


class MemorySubscription:
    def __init__(self, bus: MemoryBus, ident: int) -> None:
        self._bus, self._ident = bus, ident

    def close(self) -> None:
        self._bus._routes.pop(self._ident, None)


class MemoryBus:
    """One node's session on a :class:`MemoryNetwork` (see the module docstring)."""

    def __init__(self, network: MemoryNetwork, identity: NodeId) -> None:
        self.network = network
        self.identity = identity
        self.codec = Codec(*identity)
        # id -> (names or None, sender or None, callback, addressed)
        self._routes: dict[int, tuple[frozenset | None, NodeId | None, Callback, bool]] = {}
        self._ids = itertools.count()
        self._drops: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self.closed = False

    def publish(self, msg: mavlink.MAVLink_message, to: tuple[int, int] | None = None) -> bool:
        self.publish_addressed([msg], to)
        return True

    def publish_batch(
        self, msgs: list[mavlink.MAVLink_message], to: tuple[int, int] | None = None
    ) -> bool:
        """As :meth:`messages.bus.Bus.publish_batch`: the frames of one name, delivered in order."""
        self.publish_addressed(msgs, to)
        return True

    def publish_addressed(
        self, msgs: list[mavlink.MAVLink_message], to: tuple[int, int] | None
    ) -> bytes:
        """As :meth:`messages.bus.Bus.publish_addressed`: the frames put, one after the other."""
        if len({m.get_type() for m in msgs}) > 1:
            raise ValueError("a batch holds one message name")
        if self.closed:
            raise RuntimeError("bus is closed")
        frames = []
        for msg in msgs:
            k = key(self.identity.sysid, self.identity.compid, msg.get_type(), to)
            frames.append(self.codec.encode(msg))
            self.network.published.append((k, msg))
            self.network._deliver(k, frames[-1], None if to is None else NodeId(*to))
        return b"".join(frames)

    def publish_copies(self, name: str, payloads: list[bytes]) -> None:
        """As :meth:`messages.bus.Bus.publish_copies`: the same frames on the public key."""
        k = key(self.identity.sysid, self.identity.compid, name)
        for frame in frames_of(b"".join(payloads)):
            self.network.published.append((k, self.codec.decode(frame)))
            self.network._deliver(k, frame, None)

    def addressed_frames(self, names: list[str], sender: tuple[int, int] | None = None) -> None:
        """None: in memory the addressed frames go by callback (``subscribe(addressed=True)``);
        the real bus's FIFO read is its own tests'."""
        return None

    def may_receive(self, name: str) -> bool:
        return True  # no readers table in memory

    def subscribe(
        self,
        names: list[str] | None,
        callback: Callback,
        sender: tuple[int, int] | None = None,
        addressed: bool = False,
    ) -> MemorySubscription:
        slots = None if names is None else frozenset(_check_names(names))
        ident = next(self._ids)
        who = None if sender is None else NodeId(*sender)
        self._routes[ident] = (slots, who, callback, addressed)
        return MemorySubscription(self, ident)

    def _receive(self, k: str, frame: bytes, addressed: bool) -> None:
        if self.closed or not self._routes:
            return
        try:
            msg = Codec(*self.identity).decode(frame)
        except DecodeError:
            self._drops[k]["decode"] += 1
            return
        name = msg.get_type()
        who = (msg.get_srcSystem(), msg.get_srcComponent())
        for slots, sender, callback, to_me in list(self._routes.values()):
            if to_me != addressed:
                continue
            if (slots is None or name in slots) and (sender is None or sender == who):
                callback(msg, k)

    @property
    def drops(self) -> dict[str, dict[str, int]]:
        return {k: dict(v) for k, v in self._drops.items() if v}

    def close(self) -> None:
        self.closed = True
        self._routes.clear()
