"""Telemetry copies: the frames of the lockstep exchange, for every node but its addressee.

tandem-sim addresses each state (or sensor batch) to tandem-fc, and tandem-fc each rotor
command to tandem-sim (:mod:`messages.keys`). The recorder, the ground stations and the
bridge still get every one of them on its public key, with its own signature, but held and
sent in batches: one put per message name when the sender flushes (at each control tick,
before it waits). Per exchange, the publisher then writes one link instead of three and the
listeners wake once per batch instead of once per frame (measured: the recorder's CPU per
lockstep tick 9.5 -> 4.9 ms, docs/BENCHMARKS.md "The lockstep exchange, addressed"). The
frames, their order within a name and their content are those of the exchange; only their
grouping in time differs.
"""

from __future__ import annotations

from messages.dialect import mavlink


class TelemetryCopies:
    """A node's addressed frames to ``to`` and the frames it holds for their public keys, per
    message name in the order first held."""

    def __init__(self, bus, to: tuple[int, int]) -> None:
        self._bus = bus
        self._to = to
        self._frames: dict[str, list[bytes]] = {}  # name -> signed payloads sent addressed
        self._messages: dict[str, list[mavlink.MAVLink_message]] = {}  # name -> to sign later

    def send(self, msgs: list[mavlink.MAVLink_message]) -> None:
        """Publish ``msgs`` (one name) addressed to ``to`` now; hold their very frames."""
        payload = self._bus.publish_addressed(msgs, self._to)
        if payload:  # (None: fault injection dropped the put, and with it its copies)
            self._frames.setdefault(msgs[0].get_type(), []).append(payload)

    def hold(self, msgs: list[mavlink.MAVLink_message]) -> None:
        """Hold ``msgs`` (one name) for their public key alone (signed when flushed)."""
        self._messages.setdefault(msgs[0].get_type(), []).extend(msgs)

    def flush(self) -> None:
        """Publish what is held: one put per name."""
        frames, self._frames = self._frames, {}
        messages, self._messages = self._messages, {}
        for name, payloads in frames.items():
            self._bus.publish_copies(name, payloads)
        for msgs in messages.values():
            self._bus.publish_batch(msgs)
