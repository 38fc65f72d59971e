"""The vehicle side of the MAVLink mission upload (MISSION_COUNT -> REQUEST_INT/ITEM_INT -> ACK).

Fed with inbound mission messages and a wall clock (``poll``); returns the messages to send.
Items must be MAV_CMD_TANDEM_TIMED_WAYPOINT (see messages/mission.py for the encoding).
Items are requested ahead: up to ``window`` requests are outstanding at once, asked for in
blocks of half a window whenever half of them have come (each item is still requested by the
vehicle and answered by the ground, as the protocol has it, and any ground that answers each
request works unchanged; a block of requests is one batch on the bus, and a ground that answers
a block at once makes the transfer a few round trips instead of one per item). Items that
arrive after a lost one are kept. The items still missing are re-requested after
``item_timeout_s`` without one arriving, up to ``max_retries`` times, then the transfer is
cancelled. A mission replaces the stored one only when fully received and valid:
``on_accepted(MissionReference)`` is called then. A repeated last item after completion is
answered with the same ACK (the ground's ACK was lost). Download: MISSION_REQUEST_LIST gets the
count of the stored mission's items (0 for other mission types) and MISSION_REQUEST_INT each
item back as uploaded. The geofence (mission_type FENCE, items of :mod:`messages.fence`) travels
the same way when ``on_fence`` is given: a complete upload is handed to ``on_fence(items)``
(raising ValueError with the reason refuses it: MAV_MISSION_DENIED), a count of 0 or
MISSION_CLEAR_ALL (FENCE or ALL) hands it an empty list; downloads return the accepted items.
"""

from __future__ import annotations

import numpy as np

from flight.reference import MissionReference
from messages.dialect import mavlink as mav
from messages.mission import decode_waypoint

REQUEST_WINDOW = 64  # MISSION_REQUEST_INTs outstanding at once during an upload
MISSION, FENCE = mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE


class MissionServer:
    def __init__(
        self,
        sysid: int,
        compid: int,
        on_accepted,
        item_timeout_s=0.25,
        max_retries=8,
        window: int = REQUEST_WINDOW,
        on_fence=None,
    ):
        self.sysid, self.compid = sysid, compid
        self.on_accepted = on_accepted
        self.on_fence = on_fence
        self._type = MISSION  # of the transfer in progress
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.window = max(1, window)
        self._peer = None  # (sysid, compid) of the uploading ground station
        self._count = 0
        self._items: list = []  # the items received in order, 0 .. len - 1
        self._ahead: dict = {}  # seq -> item received after a missing one
        self._requested = 0  # items 0 .. this - 1 have been requested
        self._last_request_s = 0.0
        self._retries = 0
        self._last_result: tuple | None = None  # (peer, count, MAV_MISSION_RESULT, type)
        self.stored: list = []  # MISSION_ITEM_INT of the mission last accepted
        self.fence: list = []  # MISSION_ITEM_INT of the geofence last accepted

    @property
    def in_progress(self) -> bool:
        return self._peer is not None

    def handle(self, msg, now_s: float) -> list:
        """Process one inbound MISSION_COUNT / MISSION_ITEM_INT; returns replies."""
        name = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.target_system != self.sysid:
            return []
        if name == "MISSION_REQUEST_LIST":
            count = len(self._stored(msg.mission_type))
            return [mav.MAVLink_mission_count_message(peer[0], peer[1], count, msg.mission_type)]
        if name == "MISSION_REQUEST_INT":
            stored = self._stored(msg.mission_type)
            if not 0 <= msg.seq < len(stored):
                return [self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
            item = stored[msg.seq]
            return [
                mav.MAVLink_mission_item_int_message(
                    peer[0], peer[1], item.seq, item.frame, item.command, item.current,
                    item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                    item.x, item.y, item.z, item.mission_type,
                )
            ]  # fmt: skip
        if name == "MISSION_CLEAR_ALL":
            if self.on_fence is None or msg.mission_type not in (FENCE, mav.MAV_MISSION_TYPE_ALL):
                return [self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
            return [self._ack(peer, self._accept_fence([]), msg.mission_type)]
        if name == "MISSION_COUNT":
            if msg.mission_type not in self._types():
                return [self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
            if msg.count == 0 and msg.mission_type == FENCE:
                return [self._ack(peer, self._accept_fence([]), FENCE)]
            if msg.count == 0:
                return [self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE)]
            self._peer, self._count, self._items, self._ahead = peer, msg.count, [], {}
            self._type = msg.mission_type
            self._retries, self._requested = 0, 0
            return self._requests_ahead(now_s)
        if name == "MISSION_ITEM_INT":
            if self._peer is None:
                last = self._last_result
                if last and last[0] == peer and msg.seq == last[1] - 1:
                    return [self._ack(peer, last[2], last[3])]
                return []
            if peer != self._peer:
                return [self._ack(peer, mav.MAV_MISSION_DENIED, self._type)]
            if msg.mission_type != self._type:  # as PX4: an error ack, the transfer goes on
                return [self._ack(peer, mav.MAV_MISSION_ERROR, msg.mission_type)]
            if not len(self._items) <= msg.seq < self._requested:
                return []  # a duplicate or an item not asked for (yet): its request stands
            if self._type == MISSION and msg.command != mav.MAV_CMD_TANDEM_TIMED_WAYPOINT:
                return [self._finish(mav.MAV_MISSION_UNSUPPORTED)]
            self._ahead[msg.seq] = msg
            if msg.seq != len(self._items):
                return []  # kept until the missing one before it comes (re-requested by poll)
            while len(self._items) in self._ahead:
                self._items.append(self._ahead.pop(len(self._items)))
            self._retries = 0
            if len(self._items) < self._count:
                return self._requests_ahead(now_s)
            return [self._finish(self._accept())]
        return []

    def poll(self, now_s: float) -> list:
        """Re-request a missing item after the timeout; cancel after ``max_retries``."""
        if self._peer is None or now_s - self._last_request_s < self.item_timeout_s:
            return []
        self._retries += 1
        if self._retries > self.max_retries:
            return [self._finish(mav.MAV_MISSION_OPERATION_CANCELLED)]
        missing = range(len(self._items), self._requested)
        return [self._request(seq, now_s) for seq in missing if seq not in self._ahead]

    def _types(self) -> tuple[int, ...]:
        return (MISSION, FENCE) if self.on_fence is not None else (MISSION,)

    def _stored(self, mission_type: int) -> list:
        if mission_type == MISSION:
            return self.stored
        return self.fence if mission_type == FENCE else []

    def _accept_fence(self, items: list) -> int:
        try:
            self.on_fence(items)
        except ValueError:  # malformed, or refused by the fc: said by the node
            return mav.MAV_MISSION_DENIED
        self.fence = list(items)
        return mav.MAV_MISSION_ACCEPTED

    def _accept(self) -> int:
        if self._type == FENCE:
            return self._accept_fence(self._items)
        try:
            waypoints = [decode_waypoint(item) for item in self._items]
            times = np.array([w[0] for w in waypoints])
            mission = MissionReference(
                times - times[0], [w[1] for w in waypoints], [w[2] for w in waypoints]
            )
        except ValueError:
            return mav.MAV_MISSION_INVALID
        try:
            self.on_accepted(mission)
        except ValueError:  # the vehicle must not fly it (common.reach): said by the node
            return mav.MAV_MISSION_DENIED
        self.stored = list(self._items)
        return mav.MAV_MISSION_ACCEPTED

    def _finish(self, result: int):
        peer, count = self._peer, self._count
        self._peer, self._items, self._ahead = None, [], {}
        self._last_result = (peer, count, result, self._type)
        return self._ack(peer, result, self._type)

    def _requests_ahead(self, now_s: float) -> list:
        """Requests for the next items not yet asked for, up to ``window`` outstanding, once
        at most half a window is (none otherwise: the timeout counts from this item)."""
        self._last_request_s = now_s
        if self._requested - len(self._items) > self.window // 2:
            return []
        last = min(self._count, len(self._items) + self.window)
        out = [self._request(seq, now_s) for seq in range(self._requested, last)]
        self._requested = max(self._requested, last)
        return out

    def _request(self, seq: int, now_s: float):
        self._last_request_s = now_s
        return mav.MAVLink_mission_request_int_message(
            self._peer[0], self._peer[1], seq, self._type
        )

    def _ack(self, peer, result: int, mission_type: int = MISSION):
        return mav.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)
