"""Issue 24, item 1 on real processes: no key holder can lock a node out through its replay
windows, and a node restarted after a crash refuses what it accepted before.

Poisoning: a raw Zenoh session (Zenoh TLS off: it is past the transport, the frame layer
decides) sends a real tandem-fc and tandem-sim frames correctly signed with real keys a year
ahead -- from the recorder (a kind its role allows and one it does not) and from the ground
station -- and the recorder's out-of-role command at the current time; the next real
`tandem-gcs fly` completes, the drops are counted per reason (`future`, `role`) in the nodes'
logs and in `tandem-gcs status`, and no window on disk lies beyond the future bound.

Crash: a ground-station command the fc acked, the fc killed (SIGKILL) at once, restarted on
the same state as if the crash came before the windows were saved, and the captured command
replayed: refused (`before_restart`), while a fresh command is obeyed.
"""

from __future__ import annotations

import json
import signal
import time

import pytest
import zenoh

from messages import keys
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from messages.keyring import key_path, read_key
from messages.signing import TIMESTAMP_UNITS_PER_S, now_timestamp, sign_frame
from tests.sil import Node, Tap, gcs, make_config_dir, summary_of
from tests.test_security_stack import FLY, FRAME_LAYER, node_drops

pytestmark = pytest.mark.slow

GCS, FC, SIM, REC = keys.GROUND_STATION, keys.FLIGHT_CONTROLLER, keys.SIMULATOR, keys.RECORDER
YEAR = 365 * 86400 * TIMESTAMP_UNITS_PER_S
HOLD = mav.MAVLink_command_long_message(
    1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, mav.TANDEM_MODE_HOLD, 0, 0, 0, 0, 0
)
REQUEST = mav.MAVLink_command_long_message(
    1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0
)
DISARM = mav.MAVLink_command_long_message(
    1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
)
GCS_BEAT = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
REC_BEAT = mav.MAVLink_heartbeat_message(
    mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
)


def raw_session(endpoints: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


POISON = [
    (GCS, GCS_BEAT, YEAR),  # the ground station's own key
    (GCS, REQUEST, YEAR),
    (GCS, mav.MAVLink_mission_count_message(1, 1, 0, 0), YEAR),
    (REC, REC_BEAT, YEAR),  # a kind the recorder may send
    (REC, HOLD, YEAR),  # and one it may not, a year ahead
    (REC, HOLD, 0),  # and now
]
"""(signer, message, timestamp offset) of every poisoning frame."""


def name_of(frame: bytes) -> str:
    """The message name of a MAVLink 2 frame."""
    return mav.mavlink_map[int.from_bytes(frame[7:10], "little")].msgname


def test_frames_a_year_ahead_and_out_of_role_leave_the_next_fly_working(tmp_path):
    cfg = make_config_dir(tmp_path, **FRAME_LAYER)
    bus = load_bus_config(cfg, env={})
    ring = {n: read_key(key_path(bus.keyring_path, n)) for n in (GCS, REC)}
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
    raw = raw_session([bus.nodes.flight, bus.nodes.simulator])
    try:
        for node in ("sim", "fc"):
            assert gcs(cfg, "ping", "--node", node, "--timeout", "60").returncode == 0
        frames = [(signer, Codec(*signer).encode(msg), ahead) for signer, msg, ahead in POISON]
        pubs = {
            k: raw.declare_publisher(k) for k in {keys.key(*f[0], name_of(f[1])) for f in frames}
        }
        deadline = time.monotonic() + 30
        while len(raw.info.peers_zid()) < 2 or not all(p.matching_status for p in pubs.values()):
            assert time.monotonic() < deadline, "the fc and the sim never subscribed"
            time.sleep(0.05)
        time.sleep(0.5)  # both nodes' subscriptions, not just the first's
        for i in range(10):  # every frame on the links the next processes claim (0, 1, 2)
            for signer, frame, ahead in frames:
                for link in range(3):
                    ts = now_timestamp() + ahead + i
                    signed = sign_frame(frame, ring[signer], link, ts)
                    pubs[keys.key(*signer, name_of(frame))].put(signed)
            time.sleep(0.1)
        status = gcs(cfg, "status")
        fly = gcs(cfg, "fly", *FLY, "--json")
        assert fly.returncode == 0, fly.stderr
        assert summary_of(fly)["result"] == "completed"
    finally:
        raw.close()
        codes = (sim.stop(), fc.stop())
    assert codes == (0, 0)
    fc_drops = node_drops(fc.log())
    for signer, name, reason in (
        (GCS, "COMMAND_LONG", "future"),
        (GCS, "HEARTBEAT", "future"),
        (GCS, "MISSION_COUNT", "future"),
        (REC, "HEARTBEAT", "future"),
        (REC, "COMMAND_LONG", "role"),
    ):
        assert fc_drops.get((keys.key(*signer, name), reason), 0) > 0, (name, reason, fc_drops)
    assert node_drops(sim.log()).get((keys.key(*GCS, "HEARTBEAT"), "future"), 0) > 0
    for node, name in (("fc", "COMMAND_LONG"), ("sim", "HEARTBEAT")):
        assert f"drops: {node} {keys.key(*GCS, name)} future: " in status.stdout, status.stdout
    saved = json.loads((bus.state_path / "replay" / "1-1.json").read_text())["windows"]
    limit = now_timestamp() + int(bus.security.max_future_s * TIMESTAMP_UNITS_PER_S)
    assert saved and max(saved.values()) <= limit


def test_a_command_replayed_after_the_fc_crashed_is_refused(tmp_path):
    cfg = make_config_dir(tmp_path, **FRAME_LAYER)
    bus = load_bus_config(cfg, env={})
    gcs_key = read_key(key_path(bus.keyring_path, GCS))
    raw = raw_session([bus.nodes.flight])
    tap = Tap(cfg, ["COMMAND_ACK", "HEARTBEAT"])
    command_key = keys.key(*GCS, "COMMAND_LONG")

    def signed_command() -> bytes:
        return sign_frame(Codec(*GCS).encode(DISARM), gcs_key, 3, now_timestamp())

    def acked_after(frame: bytes, timeout: float, then=None) -> bool:
        before = len(tap.of("COMMAND_ACK"))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            raw.put(command_key, frame)
            if tap.wait_for(lambda: len(tap.of("COMMAND_ACK")) > before, 0.3):
                if then is not None:
                    then()
                return True
        return False

    def fc_heard() -> bool:
        before = len(tap.of("HEARTBEAT"))
        return tap.wait_for(
            lambda: any(m.get_srcComponent() == FC.compid for m in tap.of("HEARTBEAT")[before:]),
            30.0,
        )

    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
    try:
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0, fc.log()
        assert fc_heard(), fc.log()
        replay_file = bus.state_path / "replay" / "1-1.json"
        before = replay_file.read_bytes() if replay_file.exists() else None
        first = signed_command()
        assert acked_after(first, 20.0, then=lambda: fc.proc.send_signal(signal.SIGKILL))
        assert fc.stop() == -signal.SIGKILL
        # the crash came before the windows were saved (they are, once a second): the
        # window on disk is the one from before the command, whatever the timing was
        if before is None:
            replay_file.unlink(missing_ok=True)
        else:
            replay_file.write_bytes(before)
        fc = Node("fc2", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0, fc.log()
        assert fc_heard(), fc.log()
        assert not acked_after(first, 3.0)  # the replay, to the restarted fc
        assert acked_after(signed_command(), 20.0)  # a fresh command is obeyed
        assert fc.stop() == 0
    finally:
        raw.close()
        tap.close()
        if fc.alive():
            fc.stop()
    assert node_drops(fc.log()).get((command_key, "before_restart"), 0) > 0, fc.log()
