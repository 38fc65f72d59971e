"""Timed waypoints over MISSION_ITEM_INT: NED conversion, scaling, validation, round trips over the codec."""

from __future__ import annotations

import numpy as np
import pytest

from messages.codec import Codec
from messages.dialect import mavlink
from messages.mission import XY_SCALE, decode_waypoint, encode_waypoints


def spiral(n: int = 151):
    t = np.linspace(0.0, 30.0, n)
    w = 2 * np.pi / 20.0
    pos = np.column_stack([np.cos(w * t), np.sin(w * t), 0.1 * t])
    vel = np.column_stack([-w * np.sin(w * t), w * np.cos(w * t), np.full(n, 0.1)])
    return t, pos, vel


def test_waypoints_round_trip_through_frames_within_wire_resolution():
    t, pos, vel = spiral()
    gcs, fc = Codec(255, 190), Codec(1, 1)
    items = encode_waypoints(t, pos, vel, target_system=1, target_component=1)
    assert [i.seq for i in items] == list(range(len(t)))
    for k, item in enumerate(items):
        got_t, got_p, got_v = decode_waypoint(fc.decode(gcs.encode(item)))
        assert abs(got_t - t[k]) <= 1e-6 * max(1.0, t[k])  # float32 seconds
        np.testing.assert_allclose(got_p[:2], pos[k, :2], atol=0.5 / XY_SCALE)  # 0.1 mm steps
        np.testing.assert_allclose(got_p[2], pos[k, 2], atol=1e-6)  # float32 metres
        np.testing.assert_allclose(got_v, vel[k], atol=1e-6)


def test_wire_fields_are_standard_local_ned():
    items = encode_waypoints([2.0], [[1.0, 2.0, 3.0]], [[0.1, 0.2, 0.3]], 1, 1)
    item = items[0]
    assert item.frame == mavlink.MAV_FRAME_LOCAL_NED
    assert item.command == mavlink.MAV_CMD_TANDEM_TIMED_WAYPOINT
    assert item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
    assert (item.x, item.y, item.z) == (10000, -20000, -3.0)  # north = x, east = -y, down = -z
    assert (item.param1, item.param2, item.param3, item.param4) == (2.0, 0.1, -0.2, -0.3)


@pytest.mark.parametrize(
    ("times", "pos", "match"),
    [
        ([0.0, 0.0], [[0, 0, 0], [1, 0, 0]], "strictly increasing"),
        ([-1.0], [[0, 0, 0]], ">= 0"),
        ([0.0], [[np.nan, 0, 0]], "finite"),
        ([0.0], [[3e5, 0, 0]], "int32"),
        ([0.0, 1.0], [[0, 0, 0]], r"\(n, 3\)"),
    ],
)
def test_bad_waypoints_are_refused(times, pos, match):
    with pytest.raises(ValueError, match=match):
        encode_waypoints(times, pos, np.zeros((len(pos), 3)), 1, 1)


def test_decode_refuses_other_commands_and_frames():
    item = encode_waypoints([0.0], [[0, 0, 0]], [[0, 0, 0]], 1, 1)[0]
    item.frame = mavlink.MAV_FRAME_GLOBAL_INT
    with pytest.raises(ValueError, match="MAV_FRAME_LOCAL_NED"):
        decode_waypoint(item)
    item.frame, item.command = mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT
    with pytest.raises(ValueError, match="not a timed waypoint"):
        decode_waypoint(item)
