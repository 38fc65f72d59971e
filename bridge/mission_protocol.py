"""The two mission-protocol ends the bridge plays. No transport: feed messages and a clock,
send what comes back.

- :class:`ClientMissions`: the vehicle's side toward UDP clients: upload (MISSION_COUNT ->
  MISSION_REQUEST_INT or, for a client that sends legacy MISSION_ITEM, MISSION_REQUEST ->
  MISSION_ACK), download (MISSION_REQUEST_LIST -> MISSION_COUNT -> the client's own items back,
  as MISSION_ITEM_INT or MISSION_ITEM as asked), clear (MISSION_CLEAR_ALL, or a count of 0).
  The geofence (mission_type FENCE) travels the same way, as its own list; rally lists are
  empty: their downloads get a count of 0, their uploads MAV_MISSION_UNSUPPORTED. A completed
  upload is validated by ``validate(items)`` (``validate_fence`` for a fence; raising
  :class:`~bridge.mission_plan.PlanError`) before it replaces the stored list. With
  ``forward_fence``, a valid fence (or its clear) is handed on to the fc first:
  ``forward_fence(items, peer, ids, ack_type)``; the node answers the client with the fc's
  MISSION_ACK and, if accepted, :meth:`ClientMissions.store_fence` stores it.
- :class:`FcUpload`: the ground's side toward the fc on the bus, uploading timed waypoints or
  the fence.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from bridge.mission_plan import Item, PlanError
from bridge.texts import statustext
from messages.dialect import mavlink as mav

LOG = logging.getLogger("tandem.mavlink")

MISSION = mav.MAV_MISSION_TYPE_MISSION
FENCE = mav.MAV_MISSION_TYPE_FENCE


class ClientMissions:
    """Vehicle-side mission protocol for UDP clients (one transfer at a time).

    ``handle(msg, peer, now_s)`` and ``poll(now_s)`` return ``[(peer, message)]`` to send;
    ``peer`` is whatever identifies the client's address (opaque here)."""

    def __init__(
        self,
        validate: Callable[[list[Item]], None],
        on_replaced: Callable[[list[Item]], None],
        max_items: int,
        item_timeout_s: float = 0.5,
        max_retries: int = 5,
        validate_fence: Callable[[list[Item]], object] | None = None,
        on_fence: Callable[[list[Item]], None] | None = None,
        forward_fence: Callable[..., None] | None = None,
    ):
        self.validate = validate
        self.forward_fence = forward_fence
        self.on_replaced = on_replaced
        self.validate_fence = validate_fence
        self.on_fence = on_fence
        self.fence: list[Item] = []
        self.max_items = max_items
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.items: list[Item] = []
        self._upload = None  # dict: peer, ids, count, items, legacy, last_s, retries

    def handle(self, msg, peer, now_s: float) -> list:
        name = msg.get_type()
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", MISSION)
        if name == "MISSION_COUNT":
            if mission_type not in self._types():
                ack = (peer, self._ack(ids, mav.MAV_MISSION_UNSUPPORTED, mission_type))
                if mission_type != mav.MAV_MISSION_TYPE_RALLY:
                    return [ack]
                why = "rally points unsupported: RTL returns over home"
                return [ack, (peer, statustext(mav.MAV_SEVERITY_WARNING, why))]
            if msg.count == 0 and mission_type == FENCE and self.forward_fence is not None:
                self.forward_fence([], peer, ids, FENCE)
                return []  # answered with the fc's MISSION_ACK
            if msg.count == 0:
                self._replace([], mission_type)
                return [(peer, self._ack(ids, mav.MAV_MISSION_ACCEPTED, mission_type))]
            if msg.count > self.max_items:
                return [(peer, self._ack(ids, mav.MAV_MISSION_NO_SPACE, mission_type))]
            self._upload = {
                "peer": peer, "ids": ids, "count": msg.count, "items": [], "legacy": False,
                "last_s": now_s, "retries": 0, "type": mission_type,
            }  # fmt: skip
            return [(peer, self._request())]
        if name in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._upload
            if up is None or up["ids"] != ids:
                return []
            up["legacy"] = name == "MISSION_ITEM"
            if msg.seq != len(up["items"]):
                return [(peer, self._request())]
            up["items"].append(Item.from_message(msg))
            up["last_s"], up["retries"] = now_s, 0
            if len(up["items"]) < up["count"]:
                return [(peer, self._request())]
            self._upload = None
            kind = up["type"]
            try:
                (self.validate if kind == MISSION else self.validate_fence)(up["items"])
            except PlanError as exc:
                what = "mission" if kind == MISSION else "geofence"
                LOG.info("mavlink: %s refused: %s", what, exc)
                text = statustext(mav.MAV_SEVERITY_WARNING, f"{what} refused: {exc}")
                return [(peer, self._ack(ids, exc.result, kind)), (peer, text)]
            if kind == FENCE and self.forward_fence is not None:
                self.forward_fence(up["items"], peer, ids, FENCE)
                return []  # answered with the fc's MISSION_ACK
            self._replace(up["items"], kind)
            return [(peer, self._ack(ids, mav.MAV_MISSION_ACCEPTED, kind))]
        if name == "MISSION_REQUEST_LIST":
            count = len(self._list(mission_type))
            return [(peer, mav.MAVLink_mission_count_message(*ids, count, mission_type))]
        if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._list(mission_type)
            if not 0 <= msg.seq < len(items):
                return [(peer, self._ack(ids, mav.MAV_MISSION_INVALID_SEQUENCE, mission_type))]
            item = items[msg.seq]
            if name == "MISSION_REQUEST_INT":
                return [(peer, item.as_int_message(*ids, mission_type))]
            return [(peer, item.as_float_message(*ids, mission_type))]
        if name == "MISSION_CLEAR_ALL":
            forwarded = False
            for kind in self._types():
                if mission_type not in (kind, mav.MAV_MISSION_TYPE_ALL):
                    continue
                if kind == FENCE and self.forward_fence is not None:
                    self.forward_fence([], peer, ids, mission_type)
                    forwarded = True
                else:
                    self._replace([], kind)
            if forwarded:
                return []  # answered with the fc's MISSION_ACK
            return [(peer, self._ack(ids, mav.MAV_MISSION_ACCEPTED, mission_type))]
        return []  # MISSION_ACK of a download: nothing to do

    def poll(self, now_s: float) -> list:
        """Re-request a missing item after the timeout; give up after ``max_retries``."""
        up = self._upload
        if up is None or now_s - up["last_s"] < self.item_timeout_s:
            return []
        up["retries"] += 1
        up["last_s"] = now_s
        if up["retries"] > self.max_retries:
            self._upload = None
            cancelled = mav.MAV_MISSION_OPERATION_CANCELLED
            return [(up["peer"], self._ack(up["ids"], cancelled, up["type"]))]
        return [(up["peer"], self._request())]

    def store_fence(self, items: list[Item]) -> None:
        """The fence the fc accepted (empty: cleared) replaces the stored one."""
        self._replace(items, FENCE)

    def _types(self) -> tuple[int, ...]:
        """The mission types this vehicle stores (FENCE only with a fence validator)."""
        return (MISSION, FENCE) if self.validate_fence is not None else (MISSION,)

    def _list(self, mission_type: int) -> list[Item]:
        if mission_type == MISSION:
            return self.items
        return self.fence if mission_type == FENCE else []

    def _replace(self, items: list[Item], mission_type: int = MISSION) -> None:
        if mission_type == FENCE:
            self.fence = list(items)
            if self.on_fence is not None:
                self.on_fence(self.fence)
            return
        self.items = list(items)
        self.on_replaced(self.items)

    def _request(self):
        up = self._upload
        seq = len(up["items"])
        if up["legacy"]:
            return mav.MAVLink_mission_request_message(*up["ids"], seq, up["type"])
        return mav.MAVLink_mission_request_int_message(*up["ids"], seq, up["type"])

    @staticmethod
    def _ack(ids, result: int, mission_type: int = MISSION):
        return mav.MAVLink_mission_ack_message(ids[0], ids[1], result, mission_type)


class FcUpload:
    """Uploads MISSION_ITEM_INT ``items`` to the fc (``target`` sysid/compid) on the bus.

    ``start(now_s)`` gives MISSION_COUNT; ``handle(msg, now_s)`` answers the fc's requests;
    ``poll(now_s)`` re-sends the count when the fc is silent. ``result`` is None while in
    progress, else the fc's MAV_MISSION_RESULT (or OPERATION_CANCELLED after the retries).
    ``mission_type``: MISSION (timed waypoints) or FENCE (messages/fence.py items)."""

    def __init__(
        self, items: list, target: tuple[int, int], timeout_s=0.3, max_retries=5,
        mission_type: int = MISSION,
    ):  # fmt: skip
        self.items = items
        self.mission_type = mission_type
        self.target = target
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.result: int | None = None
        self._last_s = 0.0
        self._retries = 0

    def start(self, now_s: float) -> list:
        self._last_s = now_s
        return [mav.MAVLink_mission_count_message(*self.target, len(self.items), self.mission_type)]

    def handle(self, msg, now_s: float) -> list:
        if self.result is not None:
            return []
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return []
        name = msg.get_type()
        if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if not 0 <= msg.seq < len(self.items):
                return []
            self._last_s, self._retries = now_s, 0
            return [self.items[msg.seq]]
        if name == "MISSION_ACK" and msg.mission_type == self.mission_type:
            self.result = msg.type
        return []

    def poll(self, now_s: float) -> list:
        if self.result is not None or now_s - self._last_s < self.timeout_s:
            return []
        self._retries += 1
        if self._retries > self.max_retries:
            self.result = mav.MAV_MISSION_OPERATION_CANCELLED
            return []
        return self.start(now_s)
