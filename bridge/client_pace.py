"""A lockstep simulator paced for UDP clients (PX4 SITL runs at the wall clock). Pure: times
are the bridge's monotonic clock (s), passed in.

While a UDP client is connected (it sent a frame other than a non-GCS heartbeat within
PEER_FORGET_S), the simulator steps at most ``pace`` x the wall clock: MAV_CMD_TANDEM_SET_PACE
renewed every PACE_RENEW_S, lapsing PACE_LEASE_S after the last renewal (the bridge died);
lifted (pace 0) when the last client leaves. The clients are told once per connection
whether the simulator took it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Hashable
from dataclasses import dataclass

from bridge.links import PEER_FORGET_S
from messages.dialect import mavlink as mav

PACE_RENEW_S = 1.0  # s, the pace cap is renewed this often while a client is connected
PACE_LEASE_S = 5.0  # s, and lapses this long after the last renewal


class PaceAnswer(enum.Enum):
    """What the clients are told about the cap."""

    PACED = "paced"  # the simulator took it
    REFUSED = "refused"  # it refused it, or did not answer in time


@dataclass(frozen=True)
class PaceTurn:
    """One turn's effects: ``send`` a pace to ask the simulator for (0: lift it; None:
    nothing), ``answer`` to tell the clients (None: nothing new), ``lifted``: the last client
    left (log it)."""

    send: float | None = None
    answer: PaceAnswer | None = None
    lifted: bool = False


class ClientPace:
    """The cap's state for one run of connections; ``pace`` x wall clock, ``ack_timeout_s``
    the simulator's time to answer."""

    def __init__(self, pace: float, ack_timeout_s: float) -> None:
        self.pace = pace
        self.ack_timeout_s = ack_timeout_s
        self._clients: dict[Hashable, float] = {}  # client -> last frame admitted at
        self._renew_s = -math.inf  # next renewal
        self._asked_s: float | None = None  # first request of this connection (sent at)
        self._paced = False
        self._refused = False

    def heard(self, client: Hashable, now_s: float) -> None:
        """A frame from ``client`` (e.g. (link name, address)) that counts as connected."""
        self._clients[client] = now_s

    def poll(self, now_s: float) -> PaceTurn:
        """Forget silent clients; ask for, renew or lift the cap; a missing answer times out."""
        for client in [c for c, t in self._clients.items() if now_s - t > PEER_FORGET_S]:
            del self._clients[client]
        if not self._clients:
            lifted = self._asked_s is not None
            self._asked_s, self._paced, self._refused = None, False, False
            self._renew_s = -math.inf
            return PaceTurn(send=0.0, lifted=True) if lifted else PaceTurn()
        answer = None
        if self._asked_s is None:
            self._asked_s = now_s
        elif not (self._paced or self._refused) and now_s - self._asked_s > self.ack_timeout_s:
            answer = self.answered(None)
        send = None
        if now_s >= self._renew_s:
            self._renew_s = now_s + PACE_RENEW_S
            send = self.pace
        return PaceTurn(send=send, answer=answer)

    def answered(self, result: int | None) -> PaceAnswer | None:
        """The simulator's COMMAND_ACK result (None: none in time); what to tell the clients
        (None: a renewal's or the lift's answer, or told already)."""
        if self._asked_s is None or self._paced or self._refused:
            return None
        if result == mav.MAV_RESULT_ACCEPTED:
            self._paced = True
            return PaceAnswer.PACED
        self._refused = True
        return PaceAnswer.REFUSED
