"""tandem-fc's mission upload, vehicle side (flight/mission_server.py): items requested ahead in
blocks, kept when they come after a lost one, the missing ones re-requested, one item at a
time for a ground that answers one request at a time."""

from __future__ import annotations

import numpy as np

from flight.mission_server import MissionServer
from messages.dialect import mavlink as mav
from messages.mission import encode_waypoints

GROUND = mav.MAVLink(None, srcSystem=255, srcComponent=190)


def _wire(msg, sender=GROUND):
    return mav.MAVLink(None).decode(bytearray(msg.pack(sender)))


def _items(n: int) -> list:
    times = np.arange(n) * 0.1
    pos = np.stack([0.01 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
    return encode_waypoints(times, pos, np.zeros((n, 3)), 1, 1)


def _server(window: int = 8):
    accepted: list = []
    return MissionServer(1, 1, accepted.append, item_timeout_s=0.25, window=window), accepted


def _seqs(replies) -> list[int]:
    return [r.seq for r in replies if r.get_type() == "MISSION_REQUEST_INT"]


def test_items_are_requested_ahead_in_blocks_and_the_mission_arrives_whole():
    server, accepted = _server(window=8)
    items = _items(20)
    first = server.handle(_wire(mav.MAVLink_mission_count_message(1, 1, 20, 0)), 0.0)
    assert _seqs(first) == list(range(8))  # a window's worth at once
    asked = _seqs(first)
    for i in range(3):  # more than half a window outstanding: nothing more asked yet
        assert server.handle(_wire(items[i]), 0.0) == []
    more = server.handle(_wire(items[3]), 0.0)  # now half is: the next block
    assert _seqs(more) == list(range(8, 12))
    asked += _seqs(more)
    done = []
    for i in range(4, 20):
        replies = server.handle(_wire(items[i]), 0.0)
        asked += _seqs(replies)
        done += [r for r in replies if r.get_type() == "MISSION_ACK"]
    assert sorted(asked) == list(range(20))  # each item asked for once
    assert [a.type for a in done] == [mav.MAV_MISSION_ACCEPTED]
    (mission,) = accepted
    assert np.allclose(mission.times_s, np.arange(20) * 0.1)


def test_items_after_a_lost_one_are_kept_and_only_the_missing_are_asked_again():
    server, accepted = _server(window=8)
    items = _items(6)
    assert _seqs(server.handle(_wire(mav.MAVLink_mission_count_message(1, 1, 6, 0)), 0.0)) == [
        0, 1, 2, 3, 4, 5,
    ]  # fmt: skip
    server.handle(_wire(items[0]), 0.0)
    for i in (2, 4):  # 1, 3 and 5 lost
        assert server.handle(_wire(items[i]), 0.1) == []
    assert server.poll(0.2) == []  # within the timeout of the last item
    assert _seqs(server.poll(0.4)) == [1, 3, 5]
    assert server.handle(_wire(items[2]), 0.4) == []  # a duplicate: ignored
    server.handle(_wire(items[1]), 0.45)
    server.handle(_wire(items[3]), 0.45)
    assert not accepted
    (ack,) = server.handle(_wire(items[5]), 0.5)
    assert ack.type == mav.MAV_MISSION_ACCEPTED and len(accepted) == 1
    assert np.allclose(accepted[0].times_s, np.arange(6) * 0.1)


def test_a_silent_ground_cancels_the_upload_after_the_retries():
    server, accepted = _server(window=4)
    server.handle(_wire(mav.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    for k in range(1, 9):
        assert _seqs(server.poll(0.3 * k)) == [0, 1, 2]
    (ack,) = server.poll(0.3 * 9)
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED and not accepted


def test_a_window_of_one_is_the_one_item_at_a_time_protocol():
    server, accepted = _server(window=1)
    items = _items(3)
    replies = server.handle(_wire(mav.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    for i in range(3):
        assert _seqs(replies) == [i]
        replies = server.handle(_wire(items[i]), 0.0)
    assert replies[0].type == mav.MAV_MISSION_ACCEPTED and accepted


def test_an_item_of_another_mission_type_gets_an_error_and_stays_out_of_the_upload():
    """A stray fence item from the uploading ground during a mission upload (the review's
    minor point: it landed in the mission): MAV_MISSION_ERROR for its type, as PX4, and the
    mission completes with its own items."""
    server, accepted = _server(window=8)
    items = _items(3)
    server.handle(_wire(mav.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    assert server.handle(_wire(items[0]), 0.0) == []
    stray = mav.MAVLink_mission_item_int_message(
        1, 1, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1,
        5.0, 0, 0, 0, 473977420, 85455940, 0, mav.MAV_MISSION_TYPE_FENCE,
    )  # fmt: skip
    [ack] = server.handle(_wire(stray), 0.0)
    assert (ack.type, ack.mission_type) == (mav.MAV_MISSION_ERROR, mav.MAV_MISSION_TYPE_FENCE)
    assert server.in_progress
    done = [r for i in (1, 2) for r in server.handle(_wire(items[i]), 0.0)]
    assert [(r.type, r.mission_type) for r in done] == [(mav.MAV_MISSION_ACCEPTED, 0)]
    (mission,) = accepted
    assert len(mission.times_s) == 3
