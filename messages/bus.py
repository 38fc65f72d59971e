"""MAVLink 2 frames over Zenoh: publish messages, subscribe by message name and sender.

One Zenoh peer session per :class:`Bus`. Publishing encodes with the bus's
:class:`~messages.codec.Codec` and puts the frame on ``tandem/<sysid>/<compid>/<NAME>``
(reliable, blocking congestion control: lockstep needs every frame, in order).
Received bytes that do not decode, or whose header disagrees with their key, are
dropped and counted in :attr:`Bus.drops` (per key, per reason); they never reach
the node. Fault injection drops a seeded fraction of OUTGOING frames after
encoding, so the sequence numbers show the gap as a real lost frame would.

Security (``config.security.enabled``, :mod:`messages.signing`): every outgoing frame
is signed with the key of the codec's identity, every received frame is verified
with the key of the identity in its header (key ring), checked against the role table
and then against the stream's replay window (so no frame moves a window its sender may
not send on); failures are dropped and counted like bad bytes (reasons in
:data:`~messages.signing.SECURITY_REASONS`). Every refusal of a received frame
(:data:`REPORTED_REASONS`: bad bytes, wrong keys, security) is logged and reported by a
rate-limited STATUSTEXT. A bus without a key of its own may listen but not publish.
With security off every bus warns at start.

Each received frame is verified once and then handed to every local subscription
it matches (one Zenoh subscriber per message name, or one for all names when a
subscription wants everything), so overlapping subscriptions never look like replays.
zenoh-python calls subscription callbacks on a Python thread of its own (handed each frame
by the Zenoh thread that read it); :meth:`Bus.queue` hands messages on to the node's thread.
A frame addressed to one node (``publish(msg, to=...)``, :mod:`messages.keys`) reaches only
that node: its :meth:`Bus.addressed_frames`, read on the node's own thread from a Zenoh FIFO
(one thread hand-over less per frame: the lockstep exchange), or ``subscribe(...,
addressed=True)``. A bus made with ``poll_s`` (a listener that does not need each frame at once,
e.g. the recorder) takes its frames from Zenoh in blocks instead:
each Zenoh subscriber buffers into a FIFO that one thread drains every ``poll_s`` seconds,
decoding, verifying and delivering in arrival order as above. A callback costs a thread
wake-up per frame; a poll costs one per ``poll_s`` (measured: receiving half the CPU per frame).
``polled`` limits the polling to some message names (the ground station: the per-tick streams
it only follows), the others still arriving per frame.
"""

from __future__ import annotations

import collections
import functools
import itertools
import json
import logging
import random
import sys
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from messages.codec import DECODE_REASONS, Codec, DecodeError, frames_of
from messages.config import BusConfig, role_table
from messages.dialect import MESSAGE_NAMES, mavlink
from messages.inbox import AddressedFrames
from messages.keyring import KeyRingError, fingerprint, load_keyring
from messages.keys import NodeId, addressed_selector, key, parse_key, selector
from messages.signing import (
    SECURITY_REASONS,
    SIGNED_FLAG,
    FrameSigner,
    LinkClaim,
    ReplayWindows,
    signature_fields,
    signature_matches,
)
from messages.zenoh_auth import secure_zenoh_config

log = logging.getLogger(__name__)

DROP_REASONS = (
    DECODE_REASONS
    + SECURITY_REASONS
    + (
        "bad_key",  # received on a key that is not tandem/<sysid>/<compid>/<NAME>
        "key_mismatch",  # the frame's sender or message name differs from its key
        "queue_full",  # a Bus.queue was full: its oldest frame was dropped
        "callback_error",  # the subscriber's callback raised (logged)
        "not_taken",  # addressed to this node, but not a message it takes from that sender
        "injected",  # outgoing frame dropped by fault injection
    )
)
LOCAL_REASONS = ("queue_full", "callback_error", "injected")  # this process's own doing
REPORTED_REASONS = tuple(r for r in DROP_REASONS if r not in LOCAL_REASONS)
ALL_NAMES = "*"  # the routing slot of subscriptions to every message name
ADDRESSED_SLOT = "/to-me"  # a routing slot's suffix: frames addressed to this identity
WAKE_NAME = "WAKE"  # the key name of a session-local wake-up of an AddressedFrames reader
MAX_DROP_KEYS = 1024  # distinct keys with drop counters; further keys count under OTHER_KEYS
OTHER_KEYS = "(other keys)"
OPEN_TIMEOUT_MS = 2000  # a Zenoh link's handshake, given up (and retried) after this
ZENOH_TRANSPORT = {
    # Zenoh's low-latency unicast transport: a put writes its frame to the link from the
    # publishing thread (the default transport hands it to a tx thread: a wake-up per frame);
    # it needs QoS off (this bus uses one priority). A peer without it (another Zenoh
    # application, a router) is served by the default transport. Measured on loopback TLS:
    # round trip p50 ~880 -> ~520 us (docs/BENCHMARKS.md, "Issue 14 (perf)").
    "transport/unicast/lowlatency": True,
    "transport/unicast/qos/enabled": False,
    # A connect to a peer that is not up yet is retried after 0.1 s, doubling to at most 1 s
    # (Zenoh's default: 1 s doubling to 4 s, so a session opened just before its nodes heard
    # them up to 4 s late: `up` waited ~7 s for nodes that were ready in ~3 s).
    "connect/retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
    # A connect whose handshake gets no answer (a peer's port accepted by the kernel while its
    # process is busy or exiting: a one-shot `tandem-gcs` session ending) is given up after
    # 2 s and retried; Zenoh's default waits 10 s, and a session closed meanwhile waits for
    # that connect: tandem-sim took > 10 s to stop once in CI (reproduced with a listener that
    # accepts and never answers: close 9.6 s, 1.1 s with 1.5 s). A session's open with its TLS
    # link to a peer on loopback: 9-11 ms (measured idle).
    "transport/unicast/open_timeout": OPEN_TIMEOUT_MS,
}
POLL_CAPACITY = 65536  # frames a polled Zenoh subscriber buffers between polls (then it blocks)

Callback = Callable[[mavlink.MAVLink_message, str], None]


def msg_sender(msg: mavlink.MAVLink_message) -> NodeId:
    """The identity in a message's header."""
    return NodeId(msg.get_srcSystem(), msg.get_srcComponent())


def _check_names(names: Iterable[str] | None) -> list[str]:
    if names is None:
        return [ALL_NAMES]
    names = list(names)
    unknown = sorted(set(names) - MESSAGE_NAMES)
    if unknown:
        raise ValueError(f"unknown MAVLink message names: {unknown}")
    return names


class Subscription:
    """Handle of one :meth:`Bus.subscribe` call; ``close()`` stops it."""

    def __init__(self, bus: Bus, ident: int) -> None:
        self._bus: Bus | None = bus
        self._ident = ident

    def close(self) -> None:
        """Stop delivering to this subscription (idempotent)."""
        bus, self._bus = self._bus, None
        if bus is not None:
            bus._unsubscribe(self._ident)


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


class _Security:
    """The signing side (own key, link, timestamps) and verifying side (ring, windows, roles)."""

    def __init__(self, config: BusConfig, me: NodeId) -> None:
        sec = config.security
        self.roles = role_table(sec)
        ring = load_keyring(config.keyring_path)
        self.ring = {n: k for n, k in ring.items() if n in self.roles.identities}
        self.me = me
        self.signer: FrameSigner | None = None
        if me in ring:
            self.signer = FrameSigner(ring[me], LinkClaim(config.state_path, *me))
        replay_file = config.state_path / "replay" / f"{me.sysid}-{me.compid}.json"
        try:
            self.windows = ReplayWindows(
                replay_file,
                sec.max_new_stream_lag_s,
                sec.max_future_s,
                {n: fingerprint(k) for n, k in self.ring.items()},
            )
        except ValueError as exc:
            raise KeyRingError(str(exc)) from None
        missing = sorted(self.roles.identities - set(self.ring))
        if missing:
            log.warning(
                "bus %s: no key for %s in %s: their frames will be dropped",
                "/".join(map(str, me)),
                missing,
                config.keyring_path,
            )

    def verify(self, frame: bytes, msg: mavlink.MAVLink_message, via: int) -> str | None:
        """None if ``frame`` (which decoded to ``msg``, delivered by the local Zenoh
        subscriber ``via``) is to be delivered, else the reason (``"duplicate"``: already
        delivered by another local subscriber)."""
        if not frame[2] & SIGNED_FLAG:
            return "unsigned"
        sender = NodeId(msg.get_srcSystem(), msg.get_srcComponent())
        secret_key = self.ring.get(sender)
        if secret_key is None:
            return "unknown_sender"
        if not signature_matches(frame, secret_key):
            return "bad_signature"
        if not self.roles.allowed(sender, msg):
            return "role"
        link_id, timestamp = signature_fields(frame)
        stream = (sender.sysid, sender.compid, link_id, msg.get_msgId())
        return self.windows.check(stream, timestamp, frame[-6:], via)

    def close(self) -> None:
        if self.signer is not None:
            self.signer.close()
        self.windows.close()


# The Zenoh log a listening TLS session keeps when RUST_LOG is not set: only the handshakes
# its TLS listener refused (a client of another key ring, without a certificate, or not
# speaking TLS), one line each on stdout; ``tandem-gcs up`` names them (ground/tls_refusals.py)
TLS_REFUSAL_LOG = "off,zenoh_link_tls::unicast=warn"


class Bus:
    """A Zenoh session carrying MAVLink 2 frames for one sender identity (context manager)."""

    def __init__(
        self,
        config: BusConfig,
        codec: Codec,
        *,
        poll_s: float | None = None,
        polled: Iterable[str] | None = None,
        wait_peers: bool = True,
    ) -> None:
        """``poll_s``: deliver frames from a thread that drains Zenoh every ``poll_s`` seconds
        (None: Zenoh's callback per frame); ``polled``: only the frames of these message names
        (None: all; a subscription to every name is then delivered per frame);
        ``wait_peers``: the session opens once Zenoh's scouting delay (0.5 s) has passed for
        the peers to connect (False: at once, the peers connect in the background: for a
        session that waits for what it hears anyway)."""
        if poll_s is not None and not poll_s > 0:
            raise ValueError(f"poll_s must be > 0, got {poll_s}")
        if polled is not None:
            if poll_s is None:
                raise ValueError("polled names need poll_s")
            polled = frozenset(_check_names(polled))
        unknown = sorted(set(config.drop_names) - MESSAGE_NAMES)
        if unknown:
            raise ValueError(f"drop_names: unknown MAVLink message names: {unknown}")
        self.config = config
        self.codec = codec
        self.identity = NodeId(codec.sysid, codec.compid)
        # what bus.toml's readers table keeps from this identity (subscribe refuses it)
        self._withheld = config.security.withheld(self.identity)
        self._security: _Security | None = None
        if config.security.enabled:
            self._security = _Security(config, self.identity)
        else:
            print(
                f"WARNING: tandem bus {self.identity.sysid}/{self.identity.compid}: security is "
                "OFF (bus.toml [security] enabled = false): frames are neither signed nor "
                "verified, any process that reaches the bus can command the vehicle",
                file=sys.stderr,
                flush=True,
            )
        # Zenoh's own refusals (TLS handshakes, access control) reach no API, only its log: a
        # session that listens with TLS logs refused handshakes (RUST_LOG, when set, decides)
        if config.security.enabled and config.security.zenoh_tls and config.listen:
            zenoh.init_log_from_env_or(TLS_REFUSAL_LOG)
        else:
            zenoh.try_init_log_from_env()
        zconf = zenoh.Config()
        zconf.insert_json5("mode", json.dumps(config.mode))
        zconf.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
        connect = list(config.connect) + ([config.router] if config.router else [])
        zconf.insert_json5("connect/endpoints", json.dumps(connect))
        zconf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
        for path, value in ZENOH_TRANSPORT.items():
            zconf.insert_json5(path, json.dumps(value))
        if not wait_peers:
            zconf.insert_json5("open/return_conditions/connect_scouted", "false")
        if self._security is not None and config.security.zenoh_tls:
            secure_zenoh_config(
                zconf,
                config.keyring_path,
                self.identity,
                self._security.roles.identities,
                config.listen,
                connect,
                {i: config.security.withheld(i) for i in self._security.roles.identities},
                self._withheld,
            )
        self._session = zenoh.open(zconf)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._routes: dict[int, tuple[frozenset, NodeId | None, Callback]] = {}
        # slot -> (Zenoh subscriber, its delivery-path id: a frame seen again on the same
        # path was sent again; on another, it is the same put matching two subscribers)
        self._zsubs: dict[str, tuple[zenoh.Subscriber, int]] = {}
        self._poll_s = poll_s
        self._polled_names = polled
        self._retired: list[tuple[zenoh.Subscriber, int]] = []  # polled: drain, then undeclare
        # one poll at a time (delivery in arrival order); re-entrant: a callback may close
        # its subscription, which polls first
        self._poll_lock = threading.RLock()
        self._ids = itertools.count()
        self._drops: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self._unreported: collections.Counter = collections.Counter()
        self._rng = random.Random(config.drop_seed)
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._closed = False
        self._published = False
        self._stop = threading.Event()
        self._housekeeper = None
        if self._security is not None:
            self._housekeeper = threading.Thread(target=self._housekeeping, daemon=True)
            self._housekeeper.start()
        self._poller = None
        if poll_s is not None:
            self._poller = threading.Thread(target=self._poll_loop, name="bus-poll", daemon=True)
            self._poller.start()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- publishing ---------------------------------------------------------------------

    def publish(self, msg: mavlink.MAVLink_message, to: tuple[int, int] | None = None) -> bool:
        """Encode (and sign) ``msg`` and put it on its key (addressed ``to`` one node: only
        that node's :meth:`addressed_frames` or ``subscribe(addressed=True)`` take it);
        False if fault injection dropped it."""
        return self._put(msg.get_type(), [msg], to) is not None

    def publish_batch(
        self, msgs: list[mavlink.MAVLink_message], to: tuple[int, int] | None = None
    ) -> bool:
        """Publish messages of one name in one Zenoh put: each is its own signed MAVLink 2
        frame (a receiver verifies and delivers each, in order, as if put one by one), sent
        in one write. A lockstep step's IMU samples cost one link write instead of eight
        (one put over TLS: ~95 us here). False if fault injection dropped the batch."""
        return self.publish_addressed(msgs, to) is not None

    def publish_addressed(
        self, msgs: list[mavlink.MAVLink_message], to: tuple[int, int] | None
    ) -> bytes | None:
        """:meth:`publish_batch`, and the payload it put (its signed frames: for
        :meth:`publish_copies`), or None if fault injection dropped it."""
        if not msgs:
            return b""
        names = {m.get_type() for m in msgs}
        if len(names) != 1:
            raise ValueError(f"a batch holds one message name, got {sorted(names)}")
        return self._put(names.pop(), list(msgs), to)

    def publish_copies(self, name: str, payloads: list[bytes]) -> None:
        """Put the very frames of earlier :meth:`publish_addressed` payloads of ``name`` again,
        in one put on this identity's public key of ``name`` (messages.copies): the same
        signatures and timestamps, so a copy put back on the addressed key is a replay its
        addressee refuses, and a receiver of the copies sees each frame once."""
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            pub = self._publisher(key(self.codec.sysid, self.codec.compid, name))
        with self._send_lock:
            pub.put(b"".join(payloads))

    def _put(
        self, name: str, msgs: list[mavlink.MAVLink_message], to: tuple[int, int] | None = None
    ) -> bytes | None:
        k = key(self.codec.sysid, self.codec.compid, name, to)
        frames = [self.codec.encode(m) for m in msgs]
        signer = None
        if self._security is not None:
            signer = self._security.signer
            if signer is None:
                raise KeyRingError(
                    f"{self.config.keyring_path}: no key for {self.identity.sysid}/"
                    f"{self.identity.compid}: this bus may listen but not publish"
                )
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            if self._inject_drop(name):
                self._drops[k]["injected"] += len(msgs)
                return None
            pub = self._publisher(k)
        # Signing and putting under one lock: frames leave in timestamp order, as the
        # receivers' replay windows require, whichever threads publish.
        with self._send_lock:
            if signer is not None:
                frames = [signer.sign(f) for f in frames]
            payload = frames[0] if len(frames) == 1 else b"".join(frames)
            pub.put(payload)
        self._published = True
        return payload

    def _publisher(self, k: str) -> zenoh.Publisher:
        """The Zenoh publisher of key ``k`` (caller holds the lock)."""
        pub = self._publishers.get(k)
        if pub is None:
            pub = self._session.declare_publisher(
                k,
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=self.config.express,
            )
            self._publishers[k] = pub
        return pub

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
        addressed: bool = False,
    ) -> Subscription:
        """Call ``callback(msg, key)`` (on a Zenoh thread) for each message named in ``names``.

        ``names=None``: every message; ``sender=(sysid, compid)``: only from that sender;
        ``addressed``: only the frames addressed to this bus's identity (and none else).
        """
        slots = frozenset(_check_names(names))
        self._check_readable(slots)
        if addressed:
            slots = frozenset(s + ADDRESSED_SLOT for s in slots)
        who = None if sender is None else NodeId(*sender)
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            ident = next(self._ids)
            self._routes[ident] = (slots, who, callback)
            self._update_zenoh_subscribers()
        return Subscription(self, ident)

    def _check_readable(self, names: frozenset) -> None:
        kept = sorted(names & self._withheld)
        if kept:
            raise ValueError(
                f"{kept}: bus.toml's readers table keeps these from "
                f"{self.identity.sysid}/{self.identity.compid} (security.readers)"
            )

    def addressed_frames(
        self, names: list[str], sender: tuple[int, int] | None = None
    ) -> AddressedFrames:
        """The frames addressed to this node, named in ``names`` (from ``sender``), for the
        node's own thread to read (:class:`messages.inbox.AddressedFrames`: no callback
        thread between Zenoh and it); verified as every received frame, and a frame addressed
        here that is not one of these counted (``not_taken``)."""
        slots = frozenset(_check_names(names))
        self._check_readable(slots)
        who = None if sender is None else NodeId(*sender)
        wake_key = key(*self.identity, WAKE_NAME, self.identity)
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            via = next(self._ids)
            sub = self._session.declare_subscriber(
                addressed_selector(self.identity), zenoh.handlers.FifoChannel(POLL_CAPACITY)
            )

        def decode(sample: zenoh.Sample) -> list:
            k = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            if k == wake_key and not payload:
                return []  # a wake-up (NodeInbox.put, its waker)
            out = []
            for frame in frames_of(payload):
                msg = self._decode(k, frame, via)
                if msg is None:
                    continue
                if msg.get_type() not in slots or who not in (None, msg_sender(msg)):
                    self._count(k, "not_taken")
                    continue
                out.append(msg)
            return out

        def wake() -> None:
            self._session.put(wake_key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)

        return AddressedFrames(sub, decode, wake)

    def may_receive(self, name: str) -> bool:
        """False for a kind bus.toml's readers table keeps from this identity (the truth from
        the fc flying on sensors): ``subscribe`` refuses it."""
        return name not in self._withheld

    def _unsubscribe(self, ident: int) -> None:
        if self._poll_s is not None:
            self.poll()  # what arrived before the close still reaches the subscription
        with self._lock:
            if self._routes.pop(ident, None) is not None and not self._closed:
                self._update_zenoh_subscribers()

    def _update_zenoh_subscribers(self) -> None:
        """One Zenoh subscriber per wanted name, or one for all (caller holds the lock)."""
        wanted = set().union(*(slots for slots, _, _ in self._routes.values()))
        if ALL_NAMES in wanted:
            wanted = {ALL_NAMES}
        for slot in wanted - set(self._zsubs):
            name = slot.removesuffix(ADDRESSED_SLOT)
            name_or_any = None if name == ALL_NAMES else name
            if slot.endswith(ADDRESSED_SLOT):
                sel = addressed_selector(self.identity, name_or_any)
            else:
                sel = selector(name_or_any)
            polled = self._is_polled(slot)
            via = next(self._ids)
            # per frame: zenoh-python's own Python thread calls back (its default, indirect):
            # called on Zenoh's network thread instead (indirect=False) the lockstep stack ran
            # at 4.9x real time against 10.4x (docs/BENCHMARKS.md "Lockstep exchange")
            handler = (
                zenoh.handlers.FifoChannel(POLL_CAPACITY)
                if polled
                else zenoh.handlers.Callback(functools.partial(self._on_sample, via=via))
            )
            self._zsubs[slot] = (self._session.declare_subscriber(sel, handler), via)
        for slot in set(self._zsubs) - wanted:
            entry = self._zsubs.pop(slot)
            if not self._is_polled(slot):
                entry[0].undeclare()
            else:  # the next poll delivers what it holds (e.g. when an all-names one replaces it)
                self._retired.append(entry)

    def _is_polled(self, slot: str) -> bool:
        """Whether the Zenoh subscriber of ``slot`` buffers its frames for the poll thread."""
        if self._poll_s is None:
            return False
        return self._polled_names is None or slot in self._polled_names

    def poll(self) -> int:
        """A polled bus: deliver every frame its Zenoh subscribers hold now; the frame count.

        Called every ``poll_s`` by the bus's own thread (and before a subscription closes).
        """
        with self._poll_lock:
            with self._lock:
                if self._closed:
                    return 0
                polled = [e for slot, e in self._zsubs.items() if self._is_polled(slot)]
                subs = self._retired + polled
                retired, self._retired = self._retired, []
            n = 0
            for sub, via in subs:
                while (sample := sub.try_recv()) is not None:
                    self._on_sample(sample, via)
                    n += 1
            for sub, _ in retired:
                sub.undeclare()
            return n

    def _poll_loop(self) -> None:
        while not self._stop.wait(self._poll_s):
            try:
                self.poll()
            except Exception:  # never let the poller die: the bus would go deaf
                log.exception("bus poll failed")

    def _on_sample(self, sample: zenoh.Sample, via: int) -> None:
        k = str(sample.key_expr)
        for frame in frames_of(sample.payload.to_bytes()):  # one, or a publisher's batch
            msg = self._decode(k, frame, via)
            if msg is not None:
                self._deliver(k, msg)

    def _deliver(self, k: str, msg: mavlink.MAVLink_message) -> None:
        addressed = k.count("/") > 3  # (a subscription takes addressed frames or others)
        name, any_name = msg.get_type(), ALL_NAMES
        if addressed:
            name, any_name = name + ADDRESSED_SLOT, any_name + ADDRESSED_SLOT
        sender = msg_sender(msg)
        with self._lock:
            targets = [
                cb
                for slots, who, cb in self._routes.values()
                if (name in slots or any_name in slots) and (who is None or who == sender)
            ]
        for callback in targets:
            try:
                callback(msg, k)
            except Exception:
                log.exception("subscriber callback failed on %s", k)
                self._count(k, "callback_error")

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

    def _decode(self, k: str, data: bytes, via: int) -> mavlink.MAVLink_message | None:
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
        if self._security is not None:
            reason = self._security.verify(data, msg, via)
            if reason == "duplicate":
                return None  # the same put through an overlapping Zenoh subscriber
            if reason is not None:
                self._count(k, reason)
                return None
        return msg

    def _count(self, k: str, reason: str) -> None:
        with self._lock:
            if k not in self._drops and len(self._drops) >= MAX_DROP_KEYS:
                k = OTHER_KEYS  # bounded: a flood of invented keys cannot grow the counters
            self._drops[k][reason] += 1
            if reason in REPORTED_REASONS:
                self._unreported[(k, reason)] += 1

    @property
    def drops(self) -> dict[str, dict[str, int]]:
        """Snapshot of dropped frames: {key: {reason: count}} (reasons: DROP_REASONS)."""
        with self._lock:
            return {k: dict(c) for k, c in self._drops.items()}

    # -- security housekeeping ------------------------------------------------------------

    def _housekeeping(self) -> None:
        """Persist the replay windows (1 s) and report security drops (rate-limited)."""
        interval = self.config.security.report_interval_s
        last_report = -interval
        while not self._stop.wait(1.0):
            self._security.windows.save()
            if time.monotonic() - last_report >= interval and self._report_drops():
                last_report = time.monotonic()

    def _report_drops(self, publish: bool = True) -> bool:
        """Log the refusals since the last report and announce them by STATUSTEXT."""
        with self._lock:
            pending, self._unreported = self._unreported, collections.Counter()
        if not pending:
            return False
        total = sum(pending.values())
        (k, reason), n = pending.most_common(1)[0]
        sysid, compid, name = k.split("/")[1:4] if k.count("/") >= 3 else ("?", "?", k)
        text = f"bus: {total} dropped; {n} {reason} {sysid}/{compid} {name}"
        log.warning("bus %s/%s: dropped %s", *self.identity, dict(pending))
        if publish and self._security.signer is not None:
            statustext = mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, text.encode()[:50], 0, 0
            )
            try:
                self.publish(statustext)
            except RuntimeError:
                pass  # closing
        return True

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

    def links_may_queue(self) -> bool:
        """Whether a frame put may still wait in a Zenoh transmit queue: in client mode, with
        a router configured, or with a router among this session's links now (compose's
        nodes reach it through TANDEM_BUS_CONNECT). Between peers the low-latency transport
        writes each frame to its link within the put."""
        if self.config.links_queue:
            return True
        try:
            return any(True for _ in self._session.info.routers_zid())
        except zenoh.ZError:  # the session is closing: assume the worst
            return True

    def close(self, linger: bool = True) -> None:
        """Undeclare everything and close the session (idempotent, does not hang).

        Zenoh drops frames still in its transmit queue when the session closes. Between
        peers on the low-latency transport there is none (a put writes its frame to the
        link before it returns), so the close is at once; a bus whose links may queue
        (:meth:`links_may_queue`) that published waits ``config.close_linger`` s first
        (``linger=False``: its frames were answered, none is in flight). A sender that must
        know its last frames arrived needs an acknowledgement from the receiver.
        """
        if linger and self._published and not self._closed and self.links_may_queue():
            time.sleep(self.config.close_linger)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            zsubs = [sub for sub, _ in [*self._zsubs.values(), *self._retired]]
            self._zsubs = {}
            self._retired = []
            self._routes.clear()
            pubs, self._publishers = list(self._publishers.values()), {}
        self._stop.set()
        if self._housekeeper is not None:
            self._housekeeper.join(timeout=2.0)
        if self._poller is not None:
            self._poller.join(timeout=2.0)
        for sub in zsubs:
            sub.undeclare()
        for pub in pubs:
            pub.undeclare()
        try:
            self._session.close()
        except zenoh.ZError as exc:  # Zenoh's own bound on a close that stalls (10 s)
            log.warning("bus %s/%s: Zenoh session close: %s", *self.identity, exc)
        if self._security is not None:
            self._report_drops(publish=False)
            self._security.close()
