"""MAVLink 2 frames over Zenoh: publish messages, subscribe by message name and sender.

One Zenoh peer session per :class:`Bus`. Publishing encodes with the bus's
:class:`~messages.codec.Codec` and puts the frame on ``tandem/<sysid>/<compid>/<NAME>``
(reliable, blocking congestion control: lockstep needs every frame, in order).
Received bytes that do not decode, or whose header disagrees with their key, are
dropped and counted in :attr:`Bus.drops` (per key, per reason); they never reach
the node. Fault injection drops a seeded fraction of OUTGOING frames after
encoding, so the sequence numbers show the gap as a real lost frame would.

Zenoh calls subscription callbacks on its own threads; :meth:`Bus.queue` hands
messages to the node's thread instead.
"""

from __future__ import annotations

import collections
import json
import logging
import random
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from messages.codec import DECODE_REASONS, Codec, DecodeError
from messages.config import BusConfig
from messages.dialect import MESSAGE_NAMES, mavlink
from messages.keys import key, parse_key, selector

log = logging.getLogger(__name__)

DROP_REASONS = DECODE_REASONS + (
    "bad_key",  # received on a key that is not tandem/<sysid>/<compid>/<NAME>
    "key_mismatch",  # the frame's sender or message name differs from its key
    "queue_full",  # a Bus.queue was full: its oldest frame was dropped
    "callback_error",  # the subscriber's callback raised (logged)
    "injected",  # outgoing frame dropped by fault injection
)

Callback = Callable[[mavlink.MAVLink_message, str], None]


def _check_names(names: Iterable[str] | None) -> list[str | None]:
    if names is None:
        return [None]
    names = list(names)
    unknown = sorted(set(names) - MESSAGE_NAMES)
    if unknown:
        raise ValueError(f"unknown MAVLink message names: {unknown}")
    return names


class Subscription:
    """Handle of one :meth:`Bus.subscribe` call; ``close()`` stops it."""

    def __init__(self, subscribers: list) -> None:
        self._subscribers = subscribers

    def close(self) -> None:
        """Undeclare the Zenoh subscribers (idempotent)."""
        subs, self._subscribers = self._subscribers, []
        for sub in subs:
            sub.undeclare()


class BusQueue:
    """Messages received by a subscription, for the consumer's own thread.

    Bounded: when full, the OLDEST entry is dropped (counted as ``queue_full``).
    """

    def __init__(self, maxsize: int, on_overflow: Callable[[str], None]) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self._items: collections.deque = collections.deque()
        self._maxsize = maxsize
        self._cond = threading.Condition()
        self._on_overflow = on_overflow
        self.subscription: Subscription | None = None

    def put(self, msg: mavlink.MAVLink_message, k: str) -> None:
        """Append (called by the subscription)."""
        with self._cond:
            if len(self._items) >= self._maxsize:
                _, old_key = self._items.popleft()
                self._on_overflow(old_key)
            self._items.append((msg, k))
            self._cond.notify()

    def get(self, timeout: float | None = None) -> tuple[mavlink.MAVLink_message, str] | None:
        """Next (msg, key), waiting up to ``timeout`` s (None: forever, 0: no wait); None if none."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items, timeout=timeout):
                return None
            return self._items.popleft()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def close(self) -> None:
        """Stop the subscription feeding this queue."""
        if self.subscription is not None:
            self.subscription.close()


class Bus:
    """A Zenoh session carrying MAVLink 2 frames for one sender identity (context manager)."""

    def __init__(self, config: BusConfig, codec: Codec) -> None:
        unknown = sorted(set(config.drop_names) - MESSAGE_NAMES)
        if unknown:
            raise ValueError(f"drop_names: unknown MAVLink message names: {unknown}")
        self.config = config
        self.codec = codec
        zconf = zenoh.Config()
        zconf.insert_json5("mode", json.dumps(config.mode))
        zconf.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
        connect = list(config.connect) + ([config.router] if config.router else [])
        zconf.insert_json5("connect/endpoints", json.dumps(connect))
        zconf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
        self._session = zenoh.open(zconf)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscriptions: list[Subscription] = []
        self._drops: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self._rng = random.Random(config.drop_seed)
        self._lock = threading.Lock()
        self._closed = False
        self._published = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- publishing ---------------------------------------------------------------------

    def publish(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode ``msg`` and put it on its key; False if fault injection dropped it."""
        name = msg.get_type()
        k = key(self.codec.sysid, self.codec.compid, name)
        frame = self.codec.encode(msg)
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            if self._inject_drop(name):
                self._drops[k]["injected"] += 1
                return False
            pub = self._publishers.get(k)
            if pub is None:
                pub = self._session.declare_publisher(
                    k,
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    express=self.config.express,
                )
                self._publishers[k] = pub
        pub.put(frame)
        self._published = True
        return True

    def _inject_drop(self, name: str) -> bool:
        cfg = self.config
        if cfg.drop_fraction <= 0.0 or (cfg.drop_names and name not in cfg.drop_names):
            return False
        return self._rng.random() < cfg.drop_fraction

    # -- subscribing --------------------------------------------------------------------

    def subscribe(
        self,
        names: list[str] | None,
        callback: Callback,
        sender: tuple[int, int] | None = None,
    ) -> Subscription:
        """Call ``callback(msg, key)`` (on a Zenoh thread) for each message named in ``names``.

        ``names=None``: every message; ``sender=(sysid, compid)``: only from that sender.
        """
        selectors = [selector(n, sender) for n in _check_names(names)]

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            msg = self._decode(k, sample.payload.to_bytes())
            if msg is None:
                return
            try:
                callback(msg, k)
            except Exception:
                log.exception("subscriber callback failed on %s", k)
                self._count(k, "callback_error")

        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            sub = Subscription([self._session.declare_subscriber(s, on_sample) for s in selectors])
            self._subscriptions.append(sub)
        return sub

    def queue(
        self,
        names: list[str] | None,
        sender: tuple[int, int] | None = None,
        maxsize: int | None = None,
    ) -> BusQueue:
        """A :class:`BusQueue` fed by a subscription (maxsize default: config.queue_size)."""
        q = BusQueue(maxsize or self.config.queue_size, lambda k: self._count(k, "queue_full"))
        q.subscription = self.subscribe(names, q.put, sender)
        return q

    def _decode(self, k: str, data: bytes) -> mavlink.MAVLink_message | None:
        try:
            sysid, compid, name = parse_key(k)
        except ValueError:
            self._count(k, "bad_key")
            return None
        try:
            msg = self.codec.decode(data)
        except DecodeError as exc:
            self._count(k, exc.reason)
            return None
        if (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()) != (sysid, compid, name):
            self._count(k, "key_mismatch")
            return None
        return msg

    def _count(self, k: str, reason: str) -> None:
        with self._lock:
            self._drops[k][reason] += 1

    @property
    def drops(self) -> dict[str, dict[str, int]]:
        """Snapshot of dropped frames: {key: {reason: count}} (reasons: DROP_REASONS)."""
        with self._lock:
            return {k: dict(c) for k, c in self._drops.items()}

    # -- session ------------------------------------------------------------------------

    def peer_count(self) -> int:
        """Number of Zenoh peers this session is connected to now."""
        return len(self._session.info.peers_zid())

    def wait_for_peers(self, count: int, timeout: float) -> bool:
        """Wait up to ``timeout`` s until connected to at least ``count`` peers."""
        deadline = time.monotonic() + timeout
        while self.peer_count() < count:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent, does not hang).

        Zenoh drops frames still in its transmit queue when the session closes, so a
        bus that published waits ``config.close_linger`` s first. A sender that must
        know its last frames arrived needs an acknowledgement from the receiver.
        """
        if self._published and not self._closed:
            time.sleep(self.config.close_linger)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs, self._subscriptions = self._subscriptions, []
            pubs, self._publishers = list(self._publishers.values()), {}
        for sub in subs:
            sub.close()
        for pub in pubs:
            pub.undeclare()
        self._session.close()
