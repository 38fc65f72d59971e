"""A node thread's inbox: the frames addressed to the node, read on the node's own thread,
and the items its other threads hand it.

The lockstep exchange is one frame each way per actuator period (3,000 per 30 s flight), so
its cost per frame sets the stack's speed. A frame delivered by callback crosses three
threads: Zenoh's rx thread, zenoh-python's callback thread (decode, signature, queue) and the
node's thread. Read from a Zenoh FIFO by the node's own thread it crosses two: measured over
signed TLS between two processes (``python bench/bus_latency.py --modes tls``), a round trip of
426 us p50 against 581 us, and 218 us of CPU against 298 us in the process that waits
(docs/BENCHMARKS.md, "The lockstep exchange, addressed").

:class:`AddressedFrames` is that FIFO (``Bus.addressed_frames``). :class:`NodeInbox` puts it
together with what the node's callbacks hand over (a heartbeat, a command, a wake-up): other
threads :meth:`NodeInbox.put` an item and wake the node's thread with a session-local put of
an empty payload; a waker thread does the same every ``period_s`` while the node's thread has
waited that long, which is how :meth:`NodeInbox.get`'s timeout comes (within one period). With
no FIFO (the in-memory bus of the unit tests, and real time, whose deadlines need a precise
timeout) it is a plain queue fed by callbacks.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

Decode = Callable[[Any], list]  # a Zenoh sample -> the messages the node takes from it


class AddressedFrames:
    """A Zenoh FIFO subscriber of the frames addressed to one node, decoded (signature, role
    table, replay window: as every frame the bus takes) on the reading thread."""

    def __init__(self, subscriber, decode: Decode, wake: Callable[[], None]) -> None:
        self._subscriber = subscriber
        self._decode = decode
        self.wake = wake
        """Wake the thread blocked in :meth:`receive` (any thread; a session-local put)."""

    def receive(self) -> list:
        """Block until a sample arrives: its messages ([] for a wake-up or a dropped frame);
        raises ``zenoh.ZError`` once the session is closed."""
        return self._decode(self._subscriber.recv())

    def poll(self) -> list:
        """The messages of every sample held now, without blocking."""
        out: list = []
        while (sample := self._subscriber.try_recv()) is not None:
            out += self._decode(sample)
        return out

    def close(self) -> None:
        self._subscriber.undeclare()


class NodeInbox:
    """Items for one node's thread, in arrival order per source: the messages of
    ``frames`` (each passed through ``wrap``) and what :meth:`put` hands over."""

    @classmethod
    def addressed(
        cls,
        bus,
        names: list[str],
        sender: tuple[int, int],
        read_here: bool,
        wrap: Callable[[Any], Any] = lambda msg: msg,
    ) -> NodeInbox:
        """The inbox of the frames addressed to ``bus``'s node (``names`` from ``sender``):
        read on the node's thread from a FIFO when ``read_here`` (lockstep) and the bus has
        one, else taken by a subscription's callback (real time; the in-memory bus)."""
        frames = bus.addressed_frames(names, sender) if read_here else None
        inbox = cls(frames, wrap)
        if frames is None:
            inbox._subscriptions = [
                bus.subscribe(names, lambda m, k: inbox.put(wrap(m)), sender, addressed=True)
            ]
        return inbox

    def __init__(
        self,
        frames: AddressedFrames | None,
        wrap: Callable[[Any], Any] = lambda msg: msg,
        period_s: float = 0.05,
    ) -> None:
        self._frames = frames
        self._wrap = wrap
        self._subscriptions: list = []  # (addressed): the callbacks that feed it
        self._items: collections.deque = collections.deque()
        self._plain: queue.Queue | None = queue.Queue() if frames is None else None
        self._waiting_since: float | None = None  # monotonic s: the node's thread blocked
        self._period_s = period_s
        self._closed = threading.Event()
        if frames is not None:
            threading.Thread(target=self._wake_late, name="inbox-waker", daemon=True).start()

    def put(self, item: Any) -> None:
        """Hand ``item`` to the node's thread (any thread)."""
        if self._plain is not None:
            self._plain.put(item)
            return
        self._items.append(item)
        if self._waiting_since is not None:
            self._fifo().wake()

    def get(self, timeout: float) -> Any:
        """The next item; ``queue.Empty`` after ``timeout`` s without one (with a FIFO: at the
        first wake-up after it, within ``period_s``)."""
        if self._plain is not None:
            return self._plain.get(timeout=timeout)
        if timeout <= 0:
            return self.get_nowait()
        since = time.monotonic()
        self._waiting_since = since  # before looking: a put from now on wakes us
        try:
            while True:
                if self._items:
                    return self._items.popleft()
                got = self._fifo().receive()
                if got:
                    self._items.extend(self._wrap(m) for m in got)
                elif time.monotonic() - since >= timeout:
                    raise queue.Empty
        finally:
            self._waiting_since = None

    def get_nowait(self) -> Any:
        """The next item held now; ``queue.Empty`` if none."""
        if self._plain is not None:
            return self._plain.get_nowait()
        if not self._items:
            self._items.extend(self._wrap(m) for m in self._fifo().poll())
        if not self._items:
            raise queue.Empty
        return self._items.popleft()

    def clear(self) -> None:
        """Forget every item held now."""
        while True:
            try:
                self.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        """Stop the waker, the FIFO and the callbacks (the node's thread no longer reads)."""
        self._closed.set()
        for sub in self._subscriptions:
            sub.close()
        if self._frames is not None:
            self._frames.close()

    def _fifo(self) -> AddressedFrames:
        assert self._frames is not None  # (only the FIFO inbox gets here)
        return self._frames

    def _wake_late(self) -> None:
        while not self._closed.wait(self._period_s):
            since = self._waiting_since
            if since is not None and time.monotonic() - since >= self._period_s:
                try:
                    self._fifo().wake()
                except Exception:  # the session is closing: the reader's recv raises
                    return
