"""The vehicle side of the MAVLink mission upload (MISSION_COUNT -> REQUEST_INT/ITEM_INT -> ACK).

Fed with inbound mission messages and a wall clock (``poll``); returns the messages to send.
Items must be MAV_CMD_TANDEM_TIMED_WAYPOINT (see messages/mission.py for the encoding).
Missing items are re-requested after ``item_timeout_s``, up to ``max_retries`` times, then the
transfer is cancelled. A mission replaces the stored one only when fully received and valid:
``on_accepted(MissionReference)`` is called then. A repeated last item after completion is
answered with the same ACK (the ground's ACK was lost). Download: MISSION_REQUEST_LIST gets the
count of the stored mission's items (0 for other mission types) and MISSION_REQUEST_INT each
item back as uploaded.
"""

from __future__ import annotations

import numpy as np

from flight.reference import MissionReference
from messages.dialect import mavlink as mav
from messages.mission import decode_waypoint


class MissionServer:
    def __init__(self, sysid: int, compid: int, on_accepted, item_timeout_s=0.25, max_retries=8):
        self.sysid, self.compid = sysid, compid
        self.on_accepted = on_accepted
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self._peer = None  # (sysid, compid) of the uploading ground station
        self._count = 0
        self._items: list = []
        self._last_request_s = 0.0
        self._retries = 0
        self._last_result: tuple | None = None  # (peer, count, MAV_MISSION_RESULT)
        self.stored: list = []  # MISSION_ITEM_INT of the mission last accepted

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
            count = len(self.stored) if msg.mission_type == mav.MAV_MISSION_TYPE_MISSION else 0
            return [mav.MAVLink_mission_count_message(peer[0], peer[1], count, msg.mission_type)]
        if name == "MISSION_REQUEST_INT":
            if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(
                self.stored
            ):
                return [self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE)]
            item = self.stored[msg.seq]
            return [
                mav.MAVLink_mission_item_int_message(
                    peer[0], peer[1], item.seq, item.frame, item.command, item.current,
                    item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                    item.x, item.y, item.z, item.mission_type,
                )
            ]  # fmt: skip
        if name == "MISSION_COUNT":
            if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
                return [self._ack(peer, mav.MAV_MISSION_UNSUPPORTED)]
            if msg.count == 0:
                return [self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE)]
            self._peer, self._count, self._items = peer, msg.count, []
            self._retries = 0
            return [self._request(now_s)]
        if name == "MISSION_ITEM_INT":
            if self._peer is None:
                last = self._last_result
                if last and last[0] == peer and msg.seq == last[1] - 1:
                    return [self._ack(peer, last[2])]
                return []
            if peer != self._peer:
                return [self._ack(peer, mav.MAV_MISSION_DENIED)]
            if msg.seq != len(self._items):
                return [self._request(now_s)]
            if msg.command != mav.MAV_CMD_TANDEM_TIMED_WAYPOINT:
                return [self._finish(mav.MAV_MISSION_UNSUPPORTED)]
            self._items.append(msg)
            self._retries = 0
            if len(self._items) < self._count:
                return [self._request(now_s)]
            return [self._finish(self._accept())]
        return []

    def poll(self, now_s: float) -> list:
        """Re-request a missing item after the timeout; cancel after ``max_retries``."""
        if self._peer is None or now_s - self._last_request_s < self.item_timeout_s:
            return []
        self._retries += 1
        if self._retries > self.max_retries:
            return [self._finish(mav.MAV_MISSION_OPERATION_CANCELLED)]
        return [self._request(now_s)]

    def _accept(self) -> int:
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
        self._peer, self._items = None, []
        self._last_result = (peer, count, result)
        return self._ack(peer, result)

    def _request(self, now_s: float):
        self._last_request_s = now_s
        return mav.MAVLink_mission_request_int_message(
            self._peer[0], self._peer[1], len(self._items), mav.MAV_MISSION_TYPE_MISSION
        )

    def _ack(self, peer, result: int):
        return mav.MAVLink_mission_ack_message(
            peer[0], peer[1], result, mav.MAV_MISSION_TYPE_MISSION
        )
