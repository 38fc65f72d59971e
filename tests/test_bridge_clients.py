"""Acceptance of tandem-mavlink with real MAVLink clients (issue 11, item 8): pymavlink, MAVSDK
and MAVProxy against one lockstep stack (tandem-sim, tandem-fc, tandem-mavlink) on private
bus and UDP ports, as PX4 SITL runs: paced to the wall clock while a client is connected
(issue 25: flat out, a 1 Hz poll missed whole missions; every wait for AUTO.MISSION here
would fail). The tests run in file order on the shared stack; each leaves the vehicle
armed in HOLD (AUTO.LOITER), which is also where the next one expects it. The GCS link signs
(MAVLink 2 signing on, as on a non-loopback bind): the pymavlink ground stations sign with its
key; MAVSDK and MAVProxy use the open API link. INT32 parameters travel bytewise, as PX4 sends
them: the pymavlink steps encode and decode them as a PX4 user of pymavlink must (``_wire``,
``_number``); MAVSDK and MAVProxy do it themselves for a HEARTBEAT autopilot PX4.
"""

from __future__ import annotations

import asyncio
import hashlib
import math
import os
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.geo import HomeProjection
from bridge.udp_signing import derived_passphrase
from messages.config import free_local_ports
from tests.sil import BIN, Node, Tap, gcs, make_config_dir

pytestmark = pytest.mark.slow

HOME = HomeProjection(47.397742, 8.545594, 488.0)  # config/mavlink.toml [home]
NAN = float("nan")


class Stack:
    def __init__(self, tmp: Path):
        self.cfg = make_config_dir(
            tmp,
            **{"mavlink.toml": [(r'(\[gcs_link\][^\[]*?)signing = "auto"', r'\1signing = "on"')]},
        )
        self.passphrase = derived_passphrase(self.cfg / "keys", "gcs")
        self.gcs_port, self.api_port, self.gcs_remote, self.api_remote = free_local_ports(4)
        common = ["--config", str(self.cfg), "--mode", "lockstep"]
        self.nodes = [
            Node("sim", ["tandem-sim", *common], tmp),
            Node("fc", ["tandem-fc", "run", *common], tmp),
            Node(
                "mavlink",
                [
                    "tandem-mavlink", "--config", str(self.cfg),
                    "--gcs-port", str(self.gcs_port),
                    "--gcs-remote", f"127.0.0.1:{self.gcs_remote}",
                    "--api-port", str(self.api_port),
                    "--api-remote", f"127.0.0.1:{self.api_remote}",
                ],
                tmp,
            ),
        ]  # fmt: skip
        self.tap = Tap(self.cfg, ["TANDEM_CONTROLLER_STATUS", "HEARTBEAT", "STATUSTEXT"])

    def wait_ready(self) -> None:
        """Until the vehicle reports healthy sensors (a live state) over UDP, once per stack."""
        if getattr(self, "_ready", False):
            return
        c = self.gcs_client(heartbeat=False)
        try:
            prearm = c.M.MAV_SYS_STATUS_PREARM_CHECK
            ok = c.recv("SYS_STATUS", 120.0, lambda s: s.onboard_control_sensors_health & prearm)
            assert ok is not None, self.logs()
            self._ready = True
        finally:
            c.close()

    def gcs_client(self, heartbeat: bool = True) -> Client:
        """A pymavlink ground station on the GCS link, signing with the link's key."""
        return Client(self.gcs_remote, heartbeat, self.passphrase)

    def bus_gcs_lost(self) -> bool:
        """Whether the fc's last word on its bus ground station is its loss (a tandem-gcs
        run beats on the bus; the fc raises its GCS loss once the last one has been quiet
        for 3 s, fc.toml)."""
        said = [
            t.text
            for t in self.tap.of("STATUSTEXT")
            if t.text.startswith(("fc: GCS heartbeat lost", "fc: GCS link back"))
        ]
        return bool(said) and said[-1].startswith("fc: GCS heartbeat lost")

    def logs(self) -> str:
        return "\n".join(f"--- {n.name}\n{n.log()[-3000:]}" for n in self.nodes)

    def stop(self) -> None:
        self.tap.close()
        for node in reversed(self.nodes):
            node.stop()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("bridge"))
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


# ------------------------------------------------------------------------------ pymavlink
class Client:
    """A pymavlink ground station on the GCS link (listening where the bridge sends)."""

    def __init__(self, port: int, heartbeat: bool = True, passphrase: str | None = None):
        os.environ["MAVLINK20"] = "1"  # a MAVLink 2 client (pymavlink reads it at set_dialect)
        from pymavlink import mavutil

        mavutil.set_dialect("common")
        self.mavutil = mavutil
        self.M = mavutil.mavlink
        self.m = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        if passphrase is not None:
            self.m.setup_signing(hashlib.sha256(passphrase.encode()).digest(), sign_outgoing=True)
        self.beating = threading.Event()
        if heartbeat:
            self.beating.set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._beat = threading.Thread(target=self._heartbeats, daemon=True)
        self._beat.start()
        # a udpin connection learns where to send from the first datagram it receives
        self.first_heartbeat = self.recv("HEARTBEAT", 120.0, lambda h: h.get_srcComponent() == 1)

    def _heartbeats(self) -> None:
        while not self._stop.wait(0.5):
            if self.beating.is_set():
                with self._lock:
                    self.m.mav.heartbeat_send(
                        self.M.MAV_TYPE_GCS, self.M.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )

    def send(self, msg) -> None:
        with self._lock:
            self.m.mav.send(msg)

    def recv(self, types, timeout=3.0, cond=lambda m: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.m.recv_match(type=types, blocking=True, timeout=0.2)
            if m is not None and cond(m):
                return m
        return None

    def command(self, command, *params, timeout=3.0):
        params = list(params) + [NAN] * (7 - len(params))  # NaN in unused params, as MAVSDK
        self.send(self.M.MAVLink_command_long_message(1, 1, command, 0, *params))
        return self.recv("COMMAND_ACK", timeout, lambda a: a.command == command)

    def drain(self) -> None:
        """Drop what the socket has queued, so the next message read is a fresh one."""
        while self.m.recv_match(blocking=False) is not None:
            pass

    def position(self):
        self.drain()
        m = self.recv("LOCAL_POSITION_NED", 2.0)
        return None if m is None else np.array([m.x, m.y, m.z])

    def mode(self) -> str:
        self.drain()
        hb = self.recv("HEARTBEAT", 3.0, lambda h: h.get_srcComponent() == 1)
        return self.mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)

    def wait_mode(self, name: str, timeout: float = 3.0) -> bool:
        """True once the vehicle's HEARTBEAT shows mode ``name`` (a switch takes a status tick
        and a 1 Hz heartbeat to show)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.mode() == name:
                return True
        return False

    def close(self) -> None:
        self._stop.set()
        self._beat.join()
        self.m.close()


def _ll(north_m: float, east_m: float) -> tuple[int, int]:
    lat, lon = HOME.to_global(north_m, east_m)
    return round(lat * 1e7), round(lon * 1e7)


def _nav_items(M, start_ned, offsets):
    """NAV_WAYPOINT items (GLOBAL_RELATIVE_ALT_INT) at ``start_ned`` + each (dn, de, dup)."""
    items = []
    for i, (dn, de, dup) in enumerate(offsets):
        lat, lon = _ll(start_ned[0] + dn, start_ned[1] + de)
        items.append(
            M.MAVLink_mission_item_int_message(
                1, 1, i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                int(i == 0), 1, 0, 0, 0, NAN, lat, lon, -start_ned[2] + dup,
            )
        )  # fmt: skip
    return items


def test_pymavlink_session(stack):
    c = stack.gcs_client()
    M = c.M
    try:
        hb = c.recv("HEARTBEAT", 90.0, lambda h: h.get_srcComponent() == 1)  # start-up
        assert hb is not None, stack.logs()
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert c.m.mavlink20()
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert c.wait_mode("LOITER")
        # the vehicle is ready once its SYS_STATUS reports the sensors healthy (a live state)
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        assert c.recv("SYS_STATUS", 30.0, lambda s: s.onboard_control_sensors_health & prearm)

        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 255
        version = c.recv("AUTOPILOT_VERSION")
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert not version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

        c.send(M.MAVLink_param_request_list_message(1, 1))
        params = {}
        first = c.recv("PARAM_VALUE")
        params[first.param_index] = first
        while len(params) < first.param_count:
            p = c.recv("PARAM_VALUE", 2.0)
            assert p is not None, f"got {len(params)} of {first.param_count} parameters"
            params[p.param_index] = p
        assert sorted(params) == list(range(first.param_count))
        names = {p.param_id: p for p in params.values()}
        assert names["TDM_CABLE_LEN"].param_value == pytest.approx(1.0)
        ints = {
            n: _number(M, p) for n, p in names.items() if p.param_type == M.MAV_PARAM_TYPE_INT32
        }
        assert ints == {"TDM_CTRL_LAW": 0, "NAV_DLL_ACT": 0, "GF_ACTION": 2, "MAV_SYS_ID": 1}
        assert names["GF_ACTION"].param_value != 2.0  # the int32's bytes, not a C cast

        # streams: >= 2 Hz, GLOBAL_POSITION_INT consistent with the local z
        counts = {"LOCAL_POSITION_NED": 0, "ATTITUDE": 0}
        t0 = time.monotonic()
        local = glob = None
        while time.monotonic() - t0 < 2.0:
            m = c.recv(["LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"], 0.5)
            if m is None:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT":
                glob = m
            else:
                counts[m.get_type()] += 1
                if m.get_type() == "LOCAL_POSITION_NED":
                    local = m
        assert min(counts.values()) >= 4, counts  # >= 2 Hz over 2 s
        assert glob is not None and glob.relative_alt == pytest.approx(-local.z * 1000, abs=20)
        assert glob.alt == pytest.approx(488000 - local.z * 1000, abs=20)

        # arm with NaN in the unused parameters
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED, stack.logs()
        assert c.recv("HEARTBEAT", 3.0, lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

        # upload and download a 4-item NAV_WAYPOINT mission
        start = c.position()
        assert start is not None, stack.logs()
        items = _nav_items(M, start, [(0.15, 0, 0), (0.15, 0.15, 0.05), (0, 0.15, 0.05), (0, 0, 0)])
        c.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
        while True:
            r = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
            assert r is not None, "mission upload stalled"
            if r.get_type() == "MISSION_ACK":
                break
            assert r.get_type() == "MISSION_REQUEST_INT"
            c.send(items[r.seq])
        assert r.type == M.MAV_MISSION_ACCEPTED
        c.send(M.MAVLink_mission_request_list_message(1, 1, 0))
        assert c.recv("MISSION_COUNT").count == 4
        for i, sent in enumerate(items):
            c.send(M.MAVLink_mission_request_int_message(1, 1, i, 0))
            got = c.recv("MISSION_ITEM_INT", 2.0, lambda m, i=i: m.seq == i)
            assert (got.x, got.y, got.command, got.frame) == (sent.x, sent.y, 16, sent.frame)
        c.send(M.MAVLink_mission_ack_message(1, 1, 0, 0))

        # start with PX4's DO_SET_MODE 4/4: MISSION_CURRENT advances, the payload moves
        ack = c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)
        assert ack.result == M.MAV_RESULT_ACCEPTED, stack.logs()
        assert c.wait_mode("MISSION")
        seqs, moved = set(), 0.0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 12.0 and not (max(seqs, default=0) >= 2 and moved >= 0.1):
            m = c.recv(["MISSION_CURRENT", "LOCAL_POSITION_NED"], 1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_CURRENT":
                seqs.add(m.seq)
            else:
                moved = max(moved, float(np.linalg.norm(np.array([m.x, m.y, m.z]) - start)))
        assert max(seqs, default=0) >= 2, seqs
        assert moved >= 0.1, moved

        # hold with 4/3: the payload stays put
        ack = c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait_mode("LOITER")
        time.sleep(1.0)  # the hold reference starts where the payload was: let it settle
        a = c.position()
        time.sleep(2.0)
        b = c.position()
        assert float(np.linalg.norm(b - a)) < 0.2

        # offboard: a 10 Hz stream of one target is one go-to; the stream stopping is HOLD
        here = c.position()
        target = here + np.array([-0.2, 0.0, 0.0])
        mask = 0b110111111000  # position only

        def setpoint():
            c.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *target, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip

        def gotos():
            return [
                t.text for t in stack.tap.of("STATUSTEXT") if str(t.text).startswith("fc: GOTO [")
            ]

        before = len(gotos())
        for _ in range(3):
            setpoint()
            time.sleep(0.1)
        ack = c.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED, ack
        t0 = time.monotonic()
        while time.monotonic() - t0 < 4.0:
            setpoint()
            time.sleep(0.1)
        assert c.wait_mode("OFFBOARD")
        assert float(np.linalg.norm(c.position() - here)) > 0.1
        assert len(gotos()) - before == 1, gotos()  # the repeated target did not restart the move
        lost = c.recv("STATUSTEXT", 3.0, lambda t: "offboard setpoints lost" in t.text)
        assert lost is not None  # 1 s without setpoints: back to AUTO.LOITER
        assert c.wait_mode("LOITER")

        # SET_MESSAGE_INTERVAL: HOME_POSITION (default 0.2 Hz) at 5 Hz
        ack = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HOME_POSITION, 200000)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        t0, homes = time.monotonic(), 0
        while time.monotonic() - t0 < 2.0:
            homes += c.recv("HOME_POSITION", 0.5) is not None
        assert homes >= 6
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HOME_POSITION, 0)  # default

        # COMMAND_INT is answered; an unknown command is UNSUPPORTED, never silent
        c.send(
            M.MAVLink_command_int_message(
                1, 1, 0, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        home = c.recv("HOME_POSITION", 3.0)
        assert home is not None and home.latitude == 473977420
        ack = c.command(M.MAV_CMD_DO_SET_SERVO)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED

        # PING and TIMESYNC requests are answered
        c.send(M.MAVLink_ping_message(123456, 7, 0, 0))
        pong = c.recv("PING", 3.0, lambda p: p.seq == 7)
        assert pong is not None and (pong.time_usec, pong.target_system) == (123456, 255)
        c.send(M.MAVLink_timesync_message(0, 987654321))
        sync = c.recv("TIMESYNC", 3.0, lambda t: t.ts1 == 987654321)
        assert sync is not None and sync.tc1 > 0
        # MAVLink FTP: the parameter file opens (ACK, its size), any other path is NAKed
        for path, want in ((b"@PARAM/param.pck", (10, 128, 4, 4)), (b"/fs/x", (10, 129, 4, 1))):
            request = bytes([9, 0, 0, 4, len(path), 0, 0, 0, 0, 0, 0, 0]) + path  # OpenFileRO
            c.send(
                M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(request.ljust(251, b"\0")))
            )
            got = c.recv("FILE_TRANSFER_PROTOCOL", 3.0)
            assert got is not None
            assert (got.payload[0], got.payload[3], got.payload[5], got.payload[4]) == want
        assert got.payload[12] == 10  # FileNotFound
    finally:
        c.close()


def test_unsigned_and_forged_frames_on_the_signed_link_are_dropped_and_counted(stack):
    """Issue 24 item 2: on the signing GCS link an unsigned force-disarm and one signed with a
    wrong key are dropped (counted, reported); garbage is counted; the vehicle stays armed."""
    import socket

    c = stack.gcs_client()
    M = c.M
    try:
        assert c.recv("HEARTBEAT", 5.0, lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        disarm = M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        )
        unsigned = M.MAVLink(None, srcSystem=255, srcComponent=190)
        forged = M.MAVLink(None, srcSystem=255, srcComponent=190)
        forged.signing.secret_key = hashlib.sha256(b"not the key").digest()
        forged.signing.sign_outgoing = True
        forged.signing.timestamp = c.m.mav.signing.timestamp
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            target = ("127.0.0.1", stack.gcs_port)
            attacker.sendto(disarm.pack(unsigned), target)
            attacker.sendto(disarm.pack(forged), target)
            attacker.sendto(b"garbage!", target)
            text = c.recv("STATUSTEXT", 12.0, lambda t: "gcs link dropped" in t.text)
        assert text is not None and "1 unsigned" in text.text and "1 bad_signature" in text.text
        time.sleep(1.5)  # an obeyed disarm shows in the fc's next HEARTBEAT (issue 24: 0.37 s)
        fc = [
            h
            for h in stack.tap.of("HEARTBEAT")
            if (h.get_srcSystem(), h.get_srcComponent()) == (1, 1)
        ]
        assert fc[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # not disarmed
        status = c.recv("SYS_STATUS", 3.0)
        assert status.errors_comm >= 3
        assert stack.nodes[2].alive()
        # tandem-mavlink probe signs with the link's key from the ring (compose's healthcheck)
        probe = [str(BIN / "tandem-mavlink"), "--config", str(stack.cfg), "probe",
                 "--port", str(stack.gcs_port)]  # fmt: skip
        assert subprocess.run([*probe, "--timeout", "10"], capture_output=True).returncode == 0
        wrong = [*probe, "--timeout", "2", "--passphrase", "wrong"]
        assert subprocess.run(wrong, capture_output=True).returncode == 1
        # SETUP_SIGNING from this machine (unsigned: how a first key is set) replaces the key
        new_key = hashlib.sha256(b"a new passphrase").digest()
        setup = M.MAVLink_setup_signing_message(1, 1, list(new_key), 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as local:
            local.sendto(setup.pack(unsigned), ("127.0.0.1", stack.gcs_port))
            time.sleep(0.5)
        assert (stack.cfg / "keys" / "mavlink-gcs.key").read_text().strip() == new_key.hex()
        assert (
            c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=1.5)
            is None
        )
        c.m.setup_signing(new_key, sign_outgoing=True)  # the client takes the new key too
        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        old = hashlib.sha256(stack.passphrase.encode()).digest()  # back, for the later tests
        c.send(M.MAVLink_setup_signing_message(1, 1, list(old), 0))
        c.m.setup_signing(old, sign_outgoing=True)
        assert c.recv("STATUSTEXT", 3.0, lambda t: "new signing key" in t.text)  # rekeyed
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    finally:
        c.close()


def test_pymavlink_param_set_changes_the_running_control_law(stack):
    c = stack.gcs_client()
    M = c.M
    try:
        assert c.recv("HEARTBEAT", 10.0) is not None
        law = "TDM_CTRL_LAW"
        assert _param_set(c, law, 1, M.MAV_PARAM_TYPE_INT32) == 1  # LQR
        assert stack.tap.wait_for(
            lambda: stack.tap.of("TANDEM_CONTROLLER_STATUS")[-1].controller == 1, 3.0
        )
        assert _param_set(c, law, 0, M.MAV_PARAM_TYPE_INT32) == 0
        assert stack.tap.wait_for(
            lambda: stack.tap.of("TANDEM_CONTROLLER_STATUS")[-1].controller == 0, 3.0
        )
        # a read-only parameter: the current value comes back unchanged
        c.send(M.MAVLink_param_set_message(1, 1, b"TDM_CABLE_LEN", 2.0, M.MAV_PARAM_TYPE_REAL32))
        assert (
            c.recv("PARAM_VALUE", 3.0, lambda p: p.param_id == "TDM_CABLE_LEN").param_value == 1.0
        )
    finally:
        c.close()


def test_each_answer_goes_to_the_client_that_asked(stack):
    a, b = stack.gcs_client(), Client(stack.api_remote)  # one on each link
    M = a.M
    try:
        assert a.recv("HEARTBEAT", 10.0) and b.recv("HEARTBEAT", 10.0)
        a.drain(), b.drain()
        assert a.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == 0
        assert b.recv("COMMAND_ACK", 1.0) is None  # not b's
        assert b.command(M.MAV_CMD_DO_SET_SERVO).result == M.MAV_RESULT_UNSUPPORTED
        assert a.recv("COMMAND_ACK", 1.0) is None

        # rates are per link: GPS_RAW_INT off on the GCS link only (GET_MESSAGE_INTERVAL)
        gps = M.MAVLINK_MSG_ID_GPS_RAW_INT
        assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gps, -1).result == 0
        assert a.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, gps).result == 0
        assert a.recv("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == gps).interval_us == -1
        assert b.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, gps).result == 0
        assert b.recv("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == gps).interval_us == 200000
        a.drain()
        assert a.recv("GPS_RAW_INT", 1.0) is None
        # the telemetry PX4 sends by default, with honest values
        got = {}
        names = ["GPS_RAW_INT", "GLOBAL_POSITION_INT", "BATTERY_STATUS", "VFR_HUD", "ALTITUDE",
                 "SYSTEM_TIME", "LOCAL_POSITION_NED", "ODOMETRY", "ESTIMATOR_STATUS"]  # fmt: skip
        t0 = time.monotonic()
        while len(got) < len(names) and time.monotonic() - t0 < 5.0:
            m = b.recv(names, 0.5)
            if m is not None:
                got[m.get_type()] = m
        assert sorted(got) == sorted(names), sorted(got)
        raw, pos = got["GPS_RAW_INT"], got["GLOBAL_POSITION_INT"]
        assert raw.fix_type == M.GPS_FIX_TYPE_3D_FIX
        assert abs(raw.lat - pos.lat) < 20 and abs(raw.alt - pos.alt) < 50  # 0.2 m, 5 cm
        bat = got["BATTERY_STATUS"]
        assert (bat.voltages[0], bat.current_battery, bat.battery_remaining) == (65535, -1, -1)
        local = got["LOCAL_POSITION_NED"]
        assert got["ALTITUDE"].altitude_relative == pytest.approx(-local.z, abs=0.05)
        assert got["VFR_HUD"].alt == pytest.approx(488.0 - local.z, abs=0.05)
        assert abs(got["SYSTEM_TIME"].time_unix_usec * 1e-6 - time.time()) < 60
        assert got["ODOMETRY"].z == pytest.approx(local.z, abs=0.05)
        assert got["ESTIMATOR_STATUS"].flags & M.ESTIMATOR_POS_HORIZ_ABS
        assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gps, 0).result == 0  # default again
        # DO_CHANGE_SPEED sets the mission speed (TDM_WP_SPEED), within its limit
        assert a.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.3, -1).result == 0
        a.send(M.MAVLink_param_request_read_message(1, 1, b"TDM_WP_SPEED", -1))
        speed = a.recv("PARAM_VALUE", 3.0, lambda p: p.param_id == "TDM_WP_SPEED")
        assert speed.param_value == pytest.approx(0.3)
        assert a.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0, -1).result == M.MAV_RESULT_DENIED
        assert a.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.2, -1).result == 0
    finally:
        a.close(), b.close()


def _wire(M, value: float, kind: int) -> float:
    """The float field a PX4 client sends: an INT32's bytes (as pymavlink's mavparm packs
    them), a REAL32 as it is."""
    if kind != M.MAV_PARAM_TYPE_INT32:
        return value
    return struct.unpack(">f", struct.pack(">i", int(value)))[0]


def _number(M, p) -> float:
    """A PARAM_VALUE's value as a PX4 client reads it (MAVProxy's rule): INT32 bytewise."""
    if p.param_type != M.MAV_PARAM_TYPE_INT32:
        return p.param_value
    return struct.unpack(">i", struct.pack(">f", p.param_value))[0]


def _param_set(c, name: str, value: float, kind) -> float:
    """PARAM_SET as PX4 clients encode it; the value of the PARAM_VALUE answering it."""
    c.send(c.M.MAVLink_param_set_message(1, 1, name.encode(), _wire(c.M, value, kind), kind))
    return _number(c.M, c.recv("PARAM_VALUE", 3.0, lambda p: p.param_id == name))


def _param_read(c, name: str) -> float:
    c.send(c.M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    return _number(c.M, c.recv("PARAM_VALUE", 3.0, lambda p: p.param_id == name))


def _fly(c, items) -> None:
    """Upload ``items`` and start them (AUTO.MISSION)."""
    M = c.M
    c.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    while (r := c.recv(["MISSION_REQUEST_INT", "MISSION_ACK"])).get_type() != "MISSION_ACK":
        c.send(items[r.seq])
    assert r.type == M.MAV_MISSION_ACCEPTED
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == M.MAV_RESULT_ACCEPTED
    assert c.wait_mode("MISSION")


def test_a_text_longer_than_a_frame_is_one_message(stack):
    """pymavlink 2.4 does not join STATUSTEXT chunks: a refusal longer than 50 characters
    comes as one message (cut at a word, "..."), the next text is not a piece of it."""
    c = stack.gcs_client()
    M = c.M
    try:
        start = c.position()
        items = _nav_items(M, start, [(30.0, 0.0, 0.0)])
        c.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
        assert c.recv("MISSION_REQUEST_INT") is not None
        c.send(items[0])
        assert c.recv("MISSION_ACK").type == M.MAV_MISSION_INVALID
        text = c.recv("STATUSTEXT", 3.0, lambda t: t.text.startswith("mission refused"))
        assert text is not None and (text.id, text.chunk_seq) == (0, 0), text
        assert text.text == "mission refused: item 0 outside the geofence..."
        piece = c.recv("STATUSTEXT", 1.0)
        assert piece is None or piece.id == 0, piece  # no second chunk of it
    finally:
        c.close()


def test_mission_current_is_sent_on_change_and_at_its_rate_not_per_state(stack):
    """Issue 25 item 1: once a mission completed, MISSION_CURRENT comes at its 1 Hz stream
    rate (the simulator's state comes at 50 Hz)."""
    c = stack.gcs_client()
    M = c.M
    try:
        start = c.position()
        _fly(c, _nav_items(M, start, [(0.1, 0.0, 0.0)]))
        done = c.recv(
            "MISSION_CURRENT", 15.0, lambda m: m.mission_state == M.MISSION_STATE_COMPLETE
        )
        assert done is not None, stack.logs()
        t0, count = time.monotonic(), 0
        while time.monotonic() - t0 < 3.0:
            count += c.recv("MISSION_CURRENT", 0.5) is not None
        assert 1 <= count <= 5, count  # 1 Hz for 3 s (a flood: ~150)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED
    finally:
        c.close()


def test_gcs_loss_action_is_the_nav_dll_act_parameter(stack):
    """Issue 25 item 6 / issue 24 item 2: NAV_DLL_ACT 0 (PX4's default): a silent ground
    station changes nothing; 1: HOLD, 2: RTL, 3: LAND. Unsigned heartbeats on the signing
    link do not count."""
    import socket

    c = stack.gcs_client()
    M = c.M
    try:
        assert _param_set(c, "NAV_DLL_ACT", 0, M.MAV_PARAM_TYPE_INT32) == 0  # the default
        assert _param_set(c, "COM_DL_LOSS_T", 2.0, M.MAV_PARAM_TYPE_REAL32) == 2.0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        start = None
        for _ in range(10):
            start = c.position()
            if start is not None:
                break
        offsets = [(0.0, 0.3, 0.0), (0.3, 0.3, 0.0), (0.3, 0.0, 0.0), (0.0, -0.3, 0.0)]
        _fly(c, _nav_items(M, start, offsets + [(0.0, 0.0, 0.0), (0.0, 0.3, 0.0)]))

        # DO_CHANGE_SPEED re-plans the running mission at the new speed, from where it is
        def uploads():
            return sum("mission accepted" in str(t.text) for t in stack.tap.of("STATUSTEXT"))

        before = uploads()
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.25, -1).result == M.MAV_RESULT_ACCEPTED
        assert stack.tap.wait_for(lambda: uploads() > before, 5.0)  # the fc got the new plan
        # MISSION_SET_CURRENT: the running mission flies to item 2 next
        c.send(M.MAVLink_mission_set_current_message(1, 1, 2))
        assert c.recv("MISSION_CURRENT", 5.0, lambda m: m.seq == 2 and m.mission_state == 3)
        c.beating.clear()  # the ground station goes quiet: NAV_DLL_ACT 0, no action
        text = c.recv("STATUSTEXT", 5.0, lambda t: "GCS link lost" in t.text)
        assert text is not None and "no action (NAV_DLL_ACT 0)" in text.text, text
        assert c.wait_mode("MISSION")
        c.beating.set()
        assert c.recv("STATUSTEXT", 4.0, lambda t: "GCS link regained" in t.text) is not None
        assert _param_set(c, "NAV_DLL_ACT", 1, M.MAV_PARAM_TYPE_INT32) == 1
        unsigned = M.MAVLink(None, srcSystem=255, srcComponent=190)
        beat = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            c.beating.clear()  # quiet again; an unsigned sender's heartbeats do not hold it off
            deadline = time.monotonic() + 5.0
            text = None
            while text is None and time.monotonic() < deadline:
                other.sendto(beat.pack(unsigned), ("127.0.0.1", stack.gcs_port))
                text = c.recv("STATUSTEXT", 0.3, lambda t: "GCS link lost" in t.text)
        assert text is not None and "AUTO.LOITER (NAV_DLL_ACT 1)" in text.text, text
        assert c.wait_mode("LOITER")
        c.beating.set()
        assert c.recv("STATUSTEXT", 4.0, lambda t: "GCS link regained" in t.text) is not None
        # 2: return (AUTO.RTL), 3: land (AUTO.LAND); the regained station takes over (HOLD)
        for action, mode in ((2, "RTL"), (3, "LAND")):
            assert _param_set(c, "NAV_DLL_ACT", action, M.MAV_PARAM_TYPE_INT32) == action
            c.beating.clear()
            text = c.recv("STATUSTEXT", 5.0, lambda t: "GCS link lost" in t.text)
            assert text is not None and f"AUTO.{mode} (NAV_DLL_ACT {action})" in text.text, text
            assert c.wait_mode(mode), stack.logs()
            c.beating.set()
            assert c.recv("STATUSTEXT", 4.0, lambda t: "GCS link regained" in t.text) is not None
            assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED
            assert c.wait_mode("LOITER")
        assert _param_set(c, "NAV_DLL_ACT", 0, M.MAV_PARAM_TYPE_INT32) == 0
        assert _param_set(c, "COM_DL_LOSS_T", 10.0, M.MAV_PARAM_TYPE_REAL32) == 10.0
        assert _param_set(c, "TDM_WP_SPEED", 0.2, M.MAV_PARAM_TYPE_REAL32) == pytest.approx(0.2)
    finally:
        c.close()


# ------------------------------------------------------------------------------ MAVSDK
def _held(stack, name: str) -> float:
    """The value the bridge holds for ``name``, read by a pymavlink ground station."""
    c = stack.gcs_client()
    try:
        return _param_read(c, name)
    finally:
        c.close()


def test_mavsdk_session(stack):
    from mavsdk import ComponentType
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem
    from mavsdk.plugins.offboard import PositionNedYaw
    from mavsdk.plugins.telemetry import FixType, FlightMode

    async def first(gen):
        async for x in gen:
            return x

    async def until(gen, predicate, timeout_s):
        async def run():
            async for x in gen:
                if predicate(x):
                    return x

        return await asyncio.wait_for(run(), timeout_s)

    async def session():
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{stack.api_remote}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None
            tel, act = TelemetryAsync(system), ActionAsync(system)
            mission, off = MissionRawAsync(system), OffboardAsync(system)
            assert await until(tel.subscribe_health_all_ok(), bool, 10.0)
            # parameters: every INT32 reads as the bridge holds it (pymavlink, bytewise)
            from mavsdk.asyncio.plugins.param import ParamAsync
            from mavsdk.plugins.param import ParamError, ParamResult

            param = ParamAsync(system)
            every = await param.get_all_params()
            ints = {p.name: p.value for p in every.int_params}
            assert ints == {"TDM_CTRL_LAW": 0, "NAV_DLL_ACT": 0, "GF_ACTION": 2, "MAV_SYS_ID": 1}
            assert await param.get_param_int("GF_ACTION") == 2  # was 1073741824 (2.0's bytes)
            assert await param.get_param_float("TDM_CABLE_LEN") == pytest.approx(1.0)
            await param.set_param_int("GF_ACTION", 1)  # set in the running fc
            assert await param.get_param_int("GF_ACTION") == 1
            assert await asyncio.to_thread(_held, stack, "GF_ACTION") == 1
            await param.set_param_int("NAV_DLL_ACT", 3)
            assert await asyncio.to_thread(_held, stack, "NAV_DLL_ACT") == 3
            with pytest.raises(ParamError) as refused:  # out of range: the value stays
                await param.set_param_int("GF_ACTION", 7)
            assert refused.value.result == ParamResult.TIMEOUT  # retried, refused
            with pytest.raises(ParamError) as wrong:  # a REAL32 set as an INT32
                await param.set_param_int("TDM_WP_SPEED", 1)
            assert wrong.value.result == ParamResult.WRONG_TYPE
            await param.set_param_int("GF_ACTION", 2)
            await param.set_param_int("NAV_DLL_ACT", 0)
            assert await asyncio.to_thread(_held, stack, "GF_ACTION") == 2
            gps = await asyncio.wait_for(first(tel.subscribe_gps_info()), 5.0)
            assert gps.fix_type == FixType.FIX_3D
            battery = await asyncio.wait_for(first(tel.subscribe_battery()), 5.0)
            print(f"MAVSDK battery: {battery}")
            assert not battery.remaining_percent >= 0  # "not measured": no invented charge
            await act.set_current_speed(0.2)  # DO_CHANGE_SPEED
            assert await act.get_takeoff_altitude() == pytest.approx(2.5)  # MIS_TAKEOFF_ALT
            await act.arm()  # NaN in the unused parameters
            here = (await first(tel.subscribe_position_velocity_ned())).position
            items = []
            for i, (dn, de) in enumerate([(0.15, 0.0), (0.15, -0.15), (0.0, -0.15), (0.0, 0.0)]):
                lat, lon = _ll(here.north_m + dn, here.east_m + de)
                items.append(
                    MissionItem(i, 6, 16, int(i == 0), 1, 0, 0, 0, NAN, lat, lon, -here.down_m, 0)
                )
            await mission.upload_mission(items)
            await mission.start_mission()  # DO_SET_MODE 4/4
            progress = await until(
                mission.subscribe_mission_progress(), lambda p: p.current >= 2, 15.0
            )
            assert progress.total == 4
            await act.hold()  # DO_SET_MODE 4/3
            assert await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)
            start = (await first(tel.subscribe_position_velocity_ned())).position
            target = PositionNedYaw(start.north_m - 0.25, start.east_m, start.down_m, 0.0)
            await off.set_position_ned(target)
            await off.start()
            assert await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)

            def arrived(pv):
                return abs(pv.position.north_m - target.north_m) < 0.05

            pv = await until(tel.subscribe_position_velocity_ned(), arrived, 12.0)
            assert (
                math.hypot(pv.position.north_m - start.north_m, pv.position.east_m - start.east_m)
                > 0.2
            )
            await off.stop()
            assert await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)
            # goto_location: DO_REPOSITION (COMMAND_INT, global, altitude AMSL) to a go-to
            here = (await first(tel.subscribe_position_velocity_ned())).position
            lat, lon = HOME.to_global(here.north_m, here.east_m + 0.2)
            await act.goto_location(lat, lon, HOME.altitude_amsl(here.down_m), 0.0)

            def there(pv):
                return abs(pv.position.east_m - (here.east_m + 0.2)) < 0.05

            assert await until(tel.subscribe_position_velocity_ned(), there, 10.0)
            # upload_geofence: a square of +-1 m about here; a go-to outside it is refused
            from mavsdk.asyncio.plugins.geofence import GeofenceAsync
            from mavsdk.plugins.action import ActionError
            from mavsdk.plugins.geofence import FenceType, GeofenceData, Point, Polygon

            fence = GeofenceAsync(system)
            here = (await first(tel.subscribe_position_velocity_ned())).position
            corners = [(-1, -1), (-1, 1), (1, 1), (1, -1)]
            points = [Point(*HOME.to_global(here.north_m + n, here.east_m + e)) for n, e in corners]
            await fence.upload_geofence(GeofenceData([Polygon(points, FenceType.INCLUSION)], []))
            lat, lon = HOME.to_global(here.north_m + 1.5, here.east_m)
            with pytest.raises(ActionError):
                await act.goto_location(lat, lon, HOME.altitude_amsl(here.down_m), 0.0)
            await fence.clear_geofence()
            # takeoff: straight up to MIS_TAKEOFF_ALT (set small), then HOLD
            here = (await first(tel.subscribe_position_velocity_ned())).position
            await act.set_takeoff_altitude(-here.down_m + 0.25)
            await act.takeoff()
            assert await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 5.0)
            assert await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 15.0)
            up = (await first(tel.subscribe_position_velocity_ned())).position
            assert -up.down_m == pytest.approx(-here.down_m + 0.25, abs=0.1)

    asyncio.run(asyncio.wait_for(session(), 90.0))


# ------------------------------------------------------------------------------ MAVProxy
def test_mavproxy_session(stack, tmp_path):
    wpl = tmp_path / "mission.waypoints"
    lines = ["QGC WPL 110"]
    for i, (dn, de) in enumerate([(0.2, 0.0), (0.2, 0.2), (0.0, 0.0)]):
        lat, lon = HOME.to_global(dn, de)
        lines.append(f"{i}\t{int(i == 0)}\t3\t16\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t0.300000\t1")
    wpl.write_text("\n".join(lines) + "\n")
    far = tmp_path / "far.waypoints"
    lat, lon = HOME.to_global(30.0, 0.0)
    far.write_text(f"QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t0.300000\t1\n")
    proc = subprocess.Popen(
        [
            str(BIN / "mavproxy.py"), f"--master=udpin:127.0.0.1:{stack.api_remote}",
            f"--state-basedir={tmp_path}", "--logfile", str(tmp_path / "mav.tlog"),
        ],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},  # its lines as it prints them, not at exit
    )  # fmt: skip
    out: list[str] = []
    reader = threading.Thread(
        target=lambda: out.extend(iter(proc.stdout.readline, "")), daemon=True
    )
    reader.start()

    def wait(text, also=lambda line: True, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line and also(line) for line in list(out)):
                return True
            time.sleep(0.1)
        return False

    def send(line):
        proc.stdin.write(line + "\n")
        proc.stdin.flush()

    try:
        assert wait("Detected vehicle 1:1", timeout=20.0), "".join(out)
        detected = time.monotonic()
        # it reads @PARAM/param.pck over MAVLink FTP, as from ArduPilot
        assert wait("Received 18 parameters (ftp)"), "".join(out)
        print(f"MAVProxy: parameters {time.monotonic() - detected:.1f} s after detection")
        send("param set NAV_ACC_RAD 0.3")  # sent from MAVProxy's idle loop, retried
        for _ in range(5):
            send("param fetch NAV_ACC_RAD")
            if wait("NAV_ACC_RAD = 0.3000000", timeout=1.0):
                break
        assert wait("NAV_ACC_RAD = 0.3000000"), "".join(out)
        send("param set NAV_ACC_RAD 0.2")
        # an INT32: the first set goes as REAL32 1.0 (MAVProxy types every parameter of the
        # file REAL32), the PARAM_VALUE back is read bytewise (autopilot PX4) and teaches it
        # INT32, so the second set goes bytewise, as against PX4; a C cast would read 1.0's
        # bytes, 1065353216, and MAVProxy would say "Failed to set"
        for value in (1, 0):
            send(f"param set NAV_DLL_ACT {value}")

            def shown(line, value=value):
                return line.rstrip().endswith(f"NAV_DLL_ACT = {value}")

            for _ in range(5):
                send("param fetch NAV_DLL_ACT")
                if wait("NAV_DLL_ACT = ", shown, timeout=1.0):
                    break
            assert wait("NAV_DLL_ACT = ", shown), "".join(out)
        assert not wait("Failed to set", timeout=0.1), "".join(out)
        assert wait("Mode LOITER"), "".join(out)  # PX4's name for AUTO.LOITER
        send("arm throttle")
        assert wait("COMPONENT_ARM_DISARM: ACCEPTED"), "".join(out)
        send(f"wp load {far}")  # refused with a text longer than a frame: one line, cut
        assert wait("AP: mission refused: item 0 outside the geofence..."), "".join(out)
        send(f"wp load {wpl}")
        assert wait("MISSION_ACK: TYPE_MISSION: ACCEPTED"), "".join(out)
        send("long DO_SET_MODE 1 4 4")
        assert wait("Mode MISSION"), "".join(out)
        send("long DO_SET_MODE 1 4 3")
        n = sum("Mode LOITER" in line for line in out)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and sum("Mode LOITER" in line for line in out) <= n:
            time.sleep(0.1)
        assert sum("Mode LOITER" in line for line in out) > n, "".join(out)
    finally:
        proc.stdin.close()
        proc.terminate()
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:  # MAVProxy sometimes ignores SIGTERM at exit
            proc.kill()
            proc.wait()
    # its telemetry log holds what it sent: NAV_DLL_ACT first as REAL32 1.0, then bytewise
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    sets = []
    while (m := log.recv_match(type="PARAM_SET")) is not None:
        if m.param_id == "NAV_DLL_ACT":
            sets.append((m.param_type, struct.pack("<f", m.param_value)))
    INT32, REAL32 = mavutil.mavlink.MAV_PARAM_TYPE_INT32, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
    assert sets[0] == (REAL32, struct.pack("<f", 1.0)), sets
    assert sets[-1] == (INT32, struct.pack("<i", 0)), sets


def _upload(c, items, mission_type: int) -> int:
    """Upload ``items`` as ``mission_type``; the MISSION_ACK's result."""
    M = c.M
    c.send(M.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    while (r := c.recv(["MISSION_REQUEST_INT", "MISSION_ACK"])).get_type() != "MISSION_ACK":
        c.send(items[r.seq])
    assert r.mission_type == mission_type
    return r.type


def test_fence_legs_rally_set_home_and_a_takeoff_item(stack):
    """Issue 25 items 3 and 4 against the bridge: an uploaded exclusion circle between the
    payload and a target refuses the go-to and the mission (both ends allowed, the leg not);
    rally uploads and DO_SET_HOME are refused with the reason; a NAV_TAKEOFF mission item
    climbs to its altitude and the mission completes."""
    c = stack.gcs_client()
    M = c.M
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    try:
        assert c.command(M.MAV_CMD_DO_SET_HOME, 1).result == M.MAV_RESULT_DENIED
        assert c.recv("STATUSTEXT", 3.0, lambda t: t.text.startswith("home is fixed"))
        c.send(M.MAVLink_mission_count_message(1, 1, 1, M.MAV_MISSION_TYPE_RALLY))
        ack = c.recv("MISSION_ACK", 3.0)
        assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, 2)
        assert c.recv("STATUSTEXT", 3.0, lambda t: t.text.startswith("rally points unsupported"))

        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        here = c.position()
        lat, lon = _ll(here[0] + 0.2, here[1])
        hole = M.MAVLink_mission_item_int_message(
            1, 1, 0, frame, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0, 1,
            0.05, 0, 0, 0, lat, lon, 0, M.MAV_MISSION_TYPE_FENCE,
        )  # fmt: skip
        assert _upload(c, [hole], M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
        lat, lon = _ll(here[0] + 0.35, here[1])  # past the hole: allowed, its leg is not
        reposition = M.MAVLink_command_int_message(
            1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN, lat, lon, -here[2]
        )
        c.send(reposition)
        ack = c.recv("COMMAND_ACK", 3.0, lambda a: a.command == M.MAV_CMD_DO_REPOSITION)
        assert ack.result == M.MAV_RESULT_DENIED
        text = c.recv("STATUSTEXT", 3.0, lambda t: "leaves the uploaded geofence" in t.text)
        assert text is not None
        items = _nav_items(M, here, [(0.35, 0.0, 0.0)])
        assert _upload(c, items, M.MAV_MISSION_TYPE_MISSION) == M.MAV_MISSION_ACCEPTED
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == M.MAV_RESULT_DENIED
        refused = "mission refused: leaves the uploaded geofence"
        assert c.recv("STATUSTEXT", 3.0, lambda t: t.text.startswith(refused))
        c.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_FENCE))
        assert c.recv("MISSION_ACK", 3.0).type == M.MAV_MISSION_ACCEPTED

        # NAV_TAKEOFF as a mission item: straight up 0.3 m (lat, lon 0: here)
        takeoff = M.MAVLink_mission_item_int_message(
            1, 1, 0, frame, M.MAV_CMD_NAV_TAKEOFF, 1, 1, 0, 0, 0, NAN, 0, 0, -here[2] + 0.3
        )
        _fly(c, [takeoff])
        done = c.recv(
            "MISSION_CURRENT", 15.0, lambda m: m.mission_state == M.MISSION_STATE_COMPLETE
        )
        assert done is not None, stack.logs()
        time.sleep(1.0)  # settled in the hold at the item
        up = c.position()
        assert -up[2] == pytest.approx(-here[2] + 0.3, abs=0.05), (here, up)
        assert float(np.hypot(*(up[:2] - here[:2]))) < 0.05
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED
    finally:
        c.close()


def _square(M, north, east, half_n, half_e, seq0=0):
    """An inclusion polygon (FENCE items, global) of corners north +- half_n, east +- half_e."""
    corners = [(-half_n, -half_e), (-half_n, half_e), (half_n, half_e), (half_n, -half_e)]
    items = []
    for i, (dn, de) in enumerate(corners):
        lat, lon = _ll(north + dn, east + de)
        items.append(
            M.MAVLink_mission_item_int_message(
                1, 1, seq0 + i, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                0, 1, 4, 0, 0, 0, lat, lon, 0, M.MAV_MISSION_TYPE_FENCE,
            )
        )  # fmt: skip
    return items


def _world(ned, north_m: float) -> list[str]:
    """tandem-gcs goto's X Y Z (world, z up) ``north_m`` north of NED position ``ned``."""
    return [f"{v:.4f}" for v in (ned[0] + north_m, -ned[1], -ned[2])]


def test_an_uploaded_fence_is_the_fcs_for_every_ground_station_and_in_flight(stack):
    """Issue 25's geofence point: the fence a pymavlink client uploads is stored by the fc, so
    the bus ground station (tandem-gcs goto, fly) is refused by the fc with its reason; a fence
    the vehicle is about to leave along a running go-to triggers GF_ACTION's default (2, hold:
    AUTO.LOITER short of the target, a STATUSTEXT naming the breach, FENCE_STATUS breached);
    clearing it lifts it (the same go-to then arrives). GF_ACTION and GF_MAX_VER_DIST set by
    PARAM_SET in the running fc: 1 (warning) on an altitude breach warns, the climb goes on."""
    c = stack.gcs_client()
    M = c.M
    FENCE = M.MAV_MISSION_TYPE_FENCE
    try:
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        here = c.position()  # NED; world x = north, y = -east, z = -down
        # the fc refuses a fence without home in it (as PX4), and says why
        away = _square(M, 3.0, 3.0, 0.5, 0.5)
        assert _upload(c, away, FENCE) == M.MAV_MISSION_DENIED

        def refused() -> list[str]:  # (the fc's text and the ack reach here by two routes)
            return [t.text for t in stack.tap.of("STATUSTEXT") if "geofence refused" in t.text]

        assert stack.tap.wait_for(lambda: refused(), 5), "the fc gave no reason"
        assert "zone 0 does not allow home" in refused()[-1], refused()  # a 1st chunk
        # a square about home and the payload, its north edge 0.5 m past the payload's
        n0, e0 = here[0] / 2, here[1] / 2
        half_n, half_e = abs(here[0]) / 2 + 0.5, abs(here[1]) / 2 + 0.5
        assert _upload(c, _square(M, n0, e0, half_n, half_e), FENCE) == M.MAV_MISSION_ACCEPTED
        out = gcs(stack.cfg, "goto", *_world(here, 0.8))
        assert out.returncode == 1, out.stderr
        assert "refused: GOTO" in out.stderr and "leaves the uploaded geofence" in out.stderr
        out = gcs(stack.cfg, "fly", "spiral", "--duration", "4")  # r = 1 m: out of the square
        assert out.returncode != 0, out.stderr
        assert "leaves the uploaded geofence" in out.stderr, out.stderr
        assert c.wait_mode("LOITER")

        # in flight: a go-to of 0.8 m north, then a fence 0.3 m ahead of the payload
        c.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
        assert c.recv("MISSION_ACK", 3.0).type == M.MAV_MISSION_ACCEPTED
        here = c.position()
        target = _world(here, 0.8)
        assert gcs(stack.cfg, "goto", *target, "--no-wait").returncode == 0
        c.drain()
        edge_n = here[0] + 0.3
        half_n = (edge_n - min(0.0, here[0]) + 0.5) / 2
        square = _square(M, edge_n - half_n, here[1] / 2, half_n, abs(here[1]) / 2 + 0.5)
        assert _upload(c, square, FENCE) == M.MAV_MISSION_ACCEPTED
        text = c.recv("STATUSTEXT", 10.0, lambda t: "geofence breach" in t.text)
        assert text is not None, stack.logs()
        assert text.text.startswith("fc: geofence breach: hold (GF_ACTION 2)"), text.text
        status = c.recv("FENCE_STATUS", 3.0, lambda f: f.breach_status == 1)
        assert status is not None and status.breach_type == M.FENCE_BREACH_BOUNDARY
        assert status.breach_count >= 1
        assert c.wait_mode("LOITER")
        time.sleep(1.0)  # settled in the hold
        stopped = c.position()
        assert edge_n - 0.05 < stopped[0] < edge_n + 0.2, (edge_n, stopped)  # not at +0.8
        # clearing the fence lifts it: the go-to is taken and arrives
        c.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
        assert c.recv("MISSION_ACK", 3.0).type == M.MAV_MISSION_ACCEPTED
        assert c.recv("FENCE_STATUS", 3.0, lambda f: f.breach_status == 0) is not None
        out = gcs(stack.cfg, "goto", *target)
        assert out.returncode == 0, out.stderr
        c.drain()  # while tandem-gcs ran, the socket's buffer filled: a reply would be lost

        # GF_ACTION 1 (warning) and GF_MAX_VER_DIST, set in the running fc: a climb that was
        # accepted before the ceiling breaches it, is warned about, and goes on to its end
        INT32, REAL32 = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
        assert _param_set(c, "GF_ACTION", 7, INT32) == 2  # refused: the value stays
        assert _param_set(c, "GF_ACTION", 1, INT32) == 1
        here = c.position()
        up = [f"{here[0]:.4f}", f"{-here[1]:.4f}", f"{-here[2] + 0.4:.4f}"]
        assert gcs(stack.cfg, "goto", *up, "--no-wait").returncode == 0
        c.drain()
        ceiling = -here[2] + 0.2  # m above home (the start pose, at height 0)
        assert _param_set(c, "GF_MAX_VER_DIST", ceiling, REAL32) == pytest.approx(ceiling)
        text = c.recv("STATUSTEXT", 8.0, lambda t: "geofence breach" in t.text)
        assert text is not None and text.text.startswith("fc: geofence breach: warning")
        status = c.recv("FENCE_STATUS", 3.0, lambda f: f.breach_status == 1)
        assert status is not None and status.breach_type == M.FENCE_BREACH_MAXALT
        assert c.recv("STATUSTEXT", 8.0, lambda t: t.text.startswith("fc: GOTO complete"))
        assert -c.position()[2] == pytest.approx(-here[2] + 0.4, abs=0.05)  # flew on, warned
        assert _param_set(c, "GF_MAX_VER_DIST", 0.0, REAL32) == 0.0
        assert _param_set(c, "GF_ACTION", 2, INT32) == 2
    finally:
        c.close()
        # tandem-gcs's heartbeats stop with it: the fc's bus GCS loss (3 s, fc.toml) is raised
        # here, whatever failed above, not in the next test's mission (which it would put on
        # HOLD)
        assert stack.tap.wait_for(stack.bus_gcs_lost, 8.0), stack.logs()


def test_a_mission_of_loiter_time_and_land_items_lands(stack):
    """NAV_LOITER_TIME (1 s here) then NAV_LAND (down to the start height there): once the
    LAND item is reached the fc lands (AUTO.LAND: back to the start pose) and disarms."""
    c = stack.gcs_client()
    M = c.M
    try:
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        here = c.position()
        frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [
            M.MAVLink_mission_item_int_message(1, 1, 0, frame, M.MAV_CMD_NAV_LOITER_TIME, 1, 1,
                                               1.0, 0, 0, NAN, 0, 0, -here[2]),
            M.MAVLink_mission_item_int_message(1, 1, 1, frame, M.MAV_CMD_NAV_LAND, 0, 1,
                                               0, 0, 0, NAN, 0, 0, 0),
        ]  # fmt: skip
        _fly(c, items)
        assert c.wait_mode("LAND", 20.0), stack.logs()
        disarmed = c.recv(
            "HEARTBEAT", 30.0, lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        )
        assert disarmed is not None, stack.logs()
        time.sleep(1.0)
        assert float(np.linalg.norm(c.position())) < 0.1  # the start pose
    finally:
        c.close()


def test_rtl_climbs_returns_over_home_and_lands(stack):
    """RTL as PX4 (reported AUTO.RTL) from 0.3 m off home: up to RTL_RETURN_ALT, over home at
    that height, then tandem's land (down to the start pose, disarm), where the sim parks."""
    c = stack.gcs_client()
    M = c.M
    try:
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        here = c.position()
        lat, lon = _ll(here[0] + 0.3, here[1])
        c.send(M.MAVLink_command_int_message(
            1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
            -1, 0, 0, NAN, lat, lon, -here[2],
        ))  # fmt: skip
        away = None
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            away = c.position()
            if away is not None and abs(away[0] - here[0] - 0.3) < 0.03:
                break
        assert away is not None and abs(away[0] - here[0] - 0.3) < 0.03, (here, away)
        time.sleep(0.5)
        up = -here[2] + 0.15
        assert _param_set(c, "RTL_RETURN_ALT", up, M.MAV_PARAM_TYPE_REAL32) > 0
        assert c.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
        assert c.wait_mode("RTL"), stack.logs()
        track = []  # (north, east, up) m
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline:
            m = c.recv(["HEARTBEAT", "LOCAL_POSITION_NED"], 1.0)
            if m is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                track.append((m.x, m.y, -m.z))
            elif m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        else:
            raise AssertionError("not disarmed after RTL\n" + stack.logs())
        track_m = np.array(track)
        assert track_m[:, 2].max() > up - 0.05  # it climbed to RTL_RETURN_ALT
        over_home = np.flatnonzero(np.hypot(track_m[:, 0], track_m[:, 1]) < 0.1)
        assert len(over_home), track_m[::5]
        assert track_m[over_home[0], 2] > up - 0.05  # over home at that height, then down
        time.sleep(1.5)  # parked, not falling
        assert float(np.linalg.norm(c.position())) < 0.1  # the start pose: the local origin
    finally:
        c.close()


# ------------------------------------------------------------------------------ last: stops nodes
def test_health_and_heartbeat_follow_the_bus(stack):
    """A stale state turns SYS_STATUS unhealthy and stops the position streams; without the
    fc's HEARTBEAT the vehicle's HEARTBEAT stops too (runs last: it stops the sim and the fc)."""
    c = stack.gcs_client()
    M = c.M
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    try:
        assert c.recv("SYS_STATUS", 5.0, lambda s: s.onboard_control_sensors_health & prearm)
        sim, fc = stack.nodes[0], stack.nodes[1]
        sim.stop()
        assert c.recv("SYS_STATUS", 5.0, lambda s: s.onboard_control_sensors_health == 0)
        c.drain()
        time.sleep(0.5)
        assert c.recv("LOCAL_POSITION_NED", 1.5) is None  # no stale positions sent as fresh
        fc.stop()
        time.sleep(4.0)  # [timeouts] fc_lost_s = 3
        c.drain()
        assert c.recv("HEARTBEAT", 2.5, lambda h: h.get_srcComponent() == 1) is None
        assert stack.nodes[2].alive()  # the bridge itself keeps running
    finally:
        c.close()
