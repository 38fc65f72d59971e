"""Replay windows survive a restart (issue 12): a correctly signed ground-station command that a
real tandem-fc obeyed is refused when replayed after the fc restarted (without the persisted
window it would be a new stream within the spec's one minute, and obeyed again); a fresh
command is still obeyed after the restart. Zenoh TLS off: the replaying session is past the
transport, so the frame layer alone decides."""

from __future__ import annotations

import json
import re
import time

import pytest
import zenoh

from messages import keys
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from messages.keyring import key_path, read_key
from messages.signing import now_timestamp, sign_frame
from tests.sil import Node, Tap, gcs, make_config_dir
from tests.test_security_stack import FRAME_LAYER, node_drops

pytestmark = pytest.mark.slow

DISARM = mav.MAVLink_command_long_message(
    1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
)


def test_a_command_replayed_after_the_fc_restarted_is_refused(tmp_path):
    cfg = make_config_dir(tmp_path, **FRAME_LAYER)
    bus = load_bus_config(cfg, env={})
    gcs_key = read_key(key_path(bus.keyring_path, keys.GROUND_STATION))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([bus.nodes.flight]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    raw = zenoh.open(conf)
    tap = Tap(cfg, ["COMMAND_ACK", "HEARTBEAT"])
    command_key = keys.key(*keys.GROUND_STATION, "COMMAND_LONG")
    codec = Codec(*keys.GROUND_STATION)

    def signed_command() -> bytes:
        return sign_frame(codec.encode(DISARM), gcs_key, 3, now_timestamp())

    def acked_after(frame: bytes, timeout: float) -> bool:
        before = len(tap.of("COMMAND_ACK"))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            raw.put(command_key, frame)
            if tap.wait_for(lambda: len(tap.of("COMMAND_ACK")) > before, 0.3):
                return True
        return False

    def tap_hears_fc(timeout: float = 30.0) -> bool:
        """The tap's own link to the (new) fc is up: an ACK the fc sends now reaches it (a
        re-put of the same signed frame after a lost ACK would only be a replay)."""
        before = len(tap.of("HEARTBEAT"))
        return tap.wait_for(
            lambda: any(
                (m.get_srcSystem(), m.get_srcComponent()) == tuple(keys.FLIGHT_CONTROLLER)
                for m in tap.of("HEARTBEAT")[before:]
            ),
            timeout,
        )

    logs = []
    try:
        fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0, fc.log()
        assert tap_hears_fc(), fc.log()
        first = signed_command()
        assert acked_after(first, 20.0), fc.log()  # obeyed (re-put until the link is up)
        assert fc.stop() == 0
        logs.append(fc.log_path.read_text(errors="replace"))
        fc = Node("fc2", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0, fc.log()
        assert tap_hears_fc(), fc.log()
        assert not acked_after(first, 3.0)  # the replay, to the restarted fc
        assert acked_after(signed_command(), 20.0)  # a fresh command still works
        assert fc.stop() == 0
        logs.append(fc.log_path.read_text(errors="replace"))
    finally:
        raw.close()
        tap.close()
        if fc.alive():
            fc.stop()
    replayed = node_drops(logs[1]).get((command_key, "replayed"), 0)
    assert replayed > 0, logs[1]
    assert not re.search(r"replayed", logs[0])  # before the restart nothing was a replay
