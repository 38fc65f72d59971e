"""Bus.publish_batch: frames of one name in one Zenoh put, each its own signed MAVLink 2
frame, verified and delivered one by one in order (a lockstep step's IMU samples); a payload
that does not tile into whole frames stays one payload, refused as before."""

from __future__ import annotations

import numpy as np
import pytest

from messages import keys
from messages.bus import Bus
from messages.codec import Codec, frames_of
from messages.dialect import mavlink
from messages.sensors import ImuSample, encode_imu
from tests.test_bus_drops import secure_bus_config, wait_until


def imu(j: int):
    return encode_imu(ImuSample(2500 * (j + 1), j % 2, np.array([0.0, 0.0, 9.81]), np.zeros(3)))


def test_frames_of_splits_only_a_payload_that_tiles_into_whole_frames():
    codec = Codec(*keys.SIMULATOR)
    frames = [codec.encode(imu(j)) for j in range(3)]
    assert frames_of(b"".join(frames)) == frames
    assert frames_of(frames[0]) == [frames[0]]
    for bad in (frames[0] + b"\x00", b"".join(frames)[:-1], b"\xfd" + frames[0]):
        assert frames_of(bad) == [bad]  # one bad payload, refused (and counted) once


def test_a_batch_arrives_frame_by_frame_verified_and_in_order(tmp_path):
    cfg = secure_bus_config(tmp_path)[1].with_endpoints(listen=(), connect=())
    seen = []
    with Bus(cfg, Codec(*keys.SIMULATOR)) as bus:
        bus.subscribe(["HIGHRES_IMU"], lambda m, k: seen.append((m.time_usec, m.id)))
        for step in range(20):
            assert bus.publish_batch([imu(8 * step + j) for j in range(8)])
        assert wait_until(lambda: len(seen) == 160, timeout=10.0)
        assert seen == [(2500 * (j + 1), j % 2) for j in range(160)]
        assert bus.drops == {}
        with pytest.raises(ValueError, match="one message name"):
            bus.publish_batch([imu(0), mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)])
