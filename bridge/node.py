"""tandem-mavlink process shell: the vehicle on standard MAVLink over UDP, translated from the bus.

On the bus the bridge is 255/240: it consumes the simulator's TANDEM_SIM_STATE and the fc's
HEARTBEAT, TANDEM_CONTROLLER_STATUS, COMMAND_ACK, mission replies and STATUSTEXT, and
re-originates client requests as its own (COMMAND_LONG, the mission upload of timed waypoints,
SET_POSITION_TARGET_LOCAL_NED). On UDP it is the vehicle 1/1 (PX4 identity, see bridge/px4.py):
telemetry to every link target, each answer to the client that asked; links may be signed or
allowlisted (bridge/links.py), and the UDP ground-station loss failsafe is the bridge's
(bridge/datalink.py). All inputs are queued to one thread, which also runs the
streams and timeouts, so the translation state needs no locks.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from bridge import (
    commands,
    datalink,
    ftp,
    pings,
    streams,
    texts,
    udp_signing,
)
from bridge.bus_view import BusView
from bridge.client_pace import PACE_LEASE_S, ClientPace, PaceAnswer
from bridge.config import BridgeSettings, parse_allow
from bridge.drop_reports import DropReports
from bridge.fc_acks import PendingAcks
from bridge.geo import HomeProjection
from bridge.links import Admission, UdpLink, is_loopback
from bridge.params import param_id
from bridge.vehicle import VEHICLE_ID, Vehicle
from bridge.vehicle_params import Tunables, vehicle_params
from messages import keys
from messages.dialect import mavlink as mav
from messages.state import decode_sim_state
from messages.statustext import StatustextAssembler

LOG = logging.getLogger("tandem.mavlink")

BRIDGE_ID = keys.MAVLINK_BRIDGE
"""The bridge's identity on the bus (QGroundControl's own 255/190 is tandem-gcs's)."""

BUS_INBOUND = [
    "TANDEM_SIM_STATE",
    "TANDEM_CONTROLLER_STATUS",
    "HEARTBEAT",
    "COMMAND_ACK",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_ACK",
    "STATUSTEXT",
    "TANDEM_ESTIMATE",
    "ESTIMATOR_STATUS",
    "FENCE_STATUS",
    "MISSION_COUNT",
]


def _package_version() -> tuple[int, int, int]:
    try:
        parts = version("tandem").split(".")
    except PackageNotFoundError:
        return (0, 0, 0)
    nums = [int(p) if p.isdigit() else 0 for p in parts[:3]] + [0, 0, 0]
    return nums[0], nums[1], nums[2]


@dataclass(frozen=True)
class Inbound:
    """One frame for the loop: from the bus (no link), or from a UDP client at ``addr``."""

    msg: Any
    link: UdpLink | None = None
    addr: tuple[str, int] | None = None


class MavlinkBridge:
    """The bridge process; ``run()`` blocks until ``stop()``."""

    def __init__(self, settings: BridgeSettings, bus, keyring: Path | None = None):
        """``keyring``: the bus key ring directory, where the UDP signing keys live."""
        self.settings = settings
        cfg = self.cfg = settings.mavlink
        self.bus = bus
        self.keyring = keyring
        self.home = HomeProjection(
            cfg.home.latitude_deg, cfg.home.longitude_deg, cfg.home.altitude_amsl_m
        )
        self.tune = Tunables.of(settings)  # what PARAM_SET changes, and the fc's confirmed values
        self.streams = streams.LinkStreams(streams.default_rates_hz(cfg.rates))
        self.params = vehicle_params(settings, self.tune, VEHICLE_ID.sysid)
        self.ftp = ftp.FtpServer(
            lambda path: self.params.packed() if path == ftp.PARAM_FILE else None
        )
        self.sw_version = _package_version()
        self.seen = BusView(
            on_estimate=settings.sensors == "simulated",
            stale_s=settings.state_stale_s,
            fc_lost_s=cfg.timeouts.fc_lost_s,
        )
        self.vehicle = Vehicle(
            self, self.home, self.seen, self.tune, self.params,
            end_slack_s=2.0 * settings.control_period_s,
            max_items=cfg.mission.max_items,
            offboard_timeout_s=cfg.timeouts.offboard_setpoint_s,
        )  # fmt: skip
        self.pending = PendingAcks(cfg.timeouts.command_ack_s)
        self.in_progress: set = set()  # (addr, client command) started, not yet answered
        self.texts = StatustextAssembler()
        self._repeats = texts.RepeatLimit()
        self.datalink = datalink.DatalinkMonitor()
        self.drops = DropReports()
        # a lockstep simulator paced while UDP clients are connected
        self.client_pace = ClientPace(cfg.lockstep.client_pace, cfg.timeouts.command_ack_s)
        self.links: list[UdpLink] = []
        self._inbox: queue.Queue[Inbound] = queue.Queue()
        self._stop = threading.Event()
        for name in BUS_INBOUND:
            bus.subscribe([name], self._on_bus)

    # ------------------------------------------------------------------ plumbing
    def open_links(self) -> None:
        """Bind both UDP links; raises OSError (a port taken) or ValueError (a bad key file)."""
        cfg = self.cfg
        for link_id, (name, link) in enumerate((("gcs", cfg.gcs_link), ("api", cfg.api_link))):
            key = None
            if self.signing_on(link.signing):
                if self.keyring is None:
                    raise ValueError(f"{name} link: signing needs the key ring")
                key, source = udp_signing.load_key(self.keyring, name)
                LOG.info("%s link: MAVLink 2 signing on (key %s)", name, source)
            admission = Admission(key, tuple(parse_allow(a) for a in link.allow), link_id)
            udp = UdpLink(
                name, cfg.bind_host, link.port, link.remote_address, self._on_udp, admission,
                *VEHICLE_ID,
            )  # fmt: skip
            self.links.append(udp)
            udp.start()
            LOG.info("%s link: UDP %s:%d -> %s", name, cfg.bind_host, udp.port, link.remote or "-")

    def signing_on(self, setting: str) -> bool:
        """A link's ``signing`` setting resolved: "auto" is on unless bind_host is loopback."""
        return setting == "on" or (setting == "auto" and not is_loopback(self.cfg.bind_host))

    def _on_bus(self, msg, key) -> None:
        self._inbox.put(Inbound(msg))

    def _on_udp(self, msg, link, addr) -> None:
        self._inbox.put(Inbound(msg, link, addr))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for link in self.links:
            link.close()

    def run(self) -> None:
        while not self._stop.is_set():
            self.step()

    def step(self, timeout_s: float = 0.01) -> None:
        """One turn of the loop: the next bus or UDP message (waiting up to ``timeout_s``),
        then the streams, retries and timeouts due now."""
        try:
            got = self._inbox.get(timeout=timeout_s)
        except queue.Empty:
            pass
        else:
            try:
                if got.link is None:
                    self._handle_bus(got.msg)
                else:
                    self._handle_udp(got.msg, got.link, got.addr)
            except Exception:
                source = "bus" if got.link is None else "udp"
                LOG.exception("mavlink: %s %s rejected", source, got.msg.get_type())
        self._housekeeping(time.monotonic())

    # ---------------------------------------------------------------- sending
    def send_to(self, link: UdpLink, addr, msg) -> None:
        link.send(link.encode(msg), addr)

    def publish(self, msg) -> None:
        self.bus.publish(msg)

    def now(self) -> float:
        return time.monotonic()

    def broadcast(self, msg) -> None:
        for link in self.links:
            link.broadcast(link.encode(msg))

    def text(self, severity: int, text: str, link=None, addr=None, key: str | None = None) -> None:
        """STATUSTEXT from the vehicle (to one client, or all) in one frame (bridge/texts.py;
        the full text in the log); ``key`` rate-limits repeats."""
        if key is not None and not self._repeats.allow(key, time.monotonic()):
            return
        LOG.info("mavlink: %s", text)
        msg = texts.statustext(severity, text)
        if link is None:
            self.broadcast(msg)
        else:
            self.send_to(link, addr, msg)

    def to_fc(self, command: int, params: tuple, on_result) -> None:
        """COMMAND_LONG to the fc from 255/240; ``on_result(result or None)`` on its ACK."""
        self.bus.publish(
            mav.MAVLink_command_long_message(
                VEHICLE_ID.sysid, VEHICLE_ID.compid, command, 0, *params
            )
        )
        self.pending.sent(command, time.monotonic(), on_result)

    # ------------------------------------------------------------------ bus side
    def _handle_bus(self, msg) -> None:
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        seen = self.seen
        if name == "TANDEM_SIM_STATE" and src == keys.SIMULATOR:
            seen.sim_state(decode_sim_state(msg), now)
            self.vehicle.update_progress()
        elif name == "TANDEM_ESTIMATE" and src == VEHICLE_ID and seen.on_estimate:
            seen.estimate(msg.time_usec, msg.x, msg.std, now)
        elif name == "ESTIMATOR_STATUS" and src == VEHICLE_ID and seen.on_estimate:
            seen.fc_estimator_status = msg
        elif name == "FENCE_STATUS" and src == VEHICLE_ID:
            seen.fc_fence_status = msg  # the fc's: at its heartbeat rate and on every change
            self.broadcast(msg)
        elif name == "HEARTBEAT" and src == VEHICLE_ID:
            if seen.fc_heard(msg, now) and self.vehicle.missions.fence:
                self.vehicle.ask_fc_fence()  # a restarted fc has no fence: is ours still its?
            self.vehicle.fc_report(
                bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED), msg.custom_mode
            )
        elif name == "TANDEM_CONTROLLER_STATUS" and src == VEHICLE_ID:
            self.tune.controller = msg.controller
            self.vehicle.fc_report(self.vehicle.life.armed, msg.mode, msg.time_usec * 1e-6)
        elif name == "COMMAND_ACK" and src == keys.SIMULATOR and self._for_me(msg):
            if msg.command == mav.MAV_CMD_TANDEM_SET_PACE:
                self._pace_said(self.client_pace.answered(msg.result))
        elif name == "COMMAND_ACK" and src == VEHICLE_ID and self._for_me(msg):
            self.pending.acked(msg.command, msg.result)
        elif name == "MISSION_COUNT" and src == VEHICLE_ID and self._for_me(msg):
            if msg.mission_type == mav.MAV_MISSION_TYPE_FENCE and msg.count == 0:
                self.vehicle.fc_fence_gone()
        elif (
            name in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") and src == VEHICLE_ID
        ):
            if self._for_me(msg):
                self.vehicle.fc_mission_reply(msg)
        elif name == "STATUSTEXT" and src[0] == VEHICLE_ID.sysid:
            text = self.texts.add(msg, src)
            if text is not None:  # a vehicle text repeated within a second is sent once
                self.text(msg.severity, text, key=f"{src}:{text}")

    @staticmethod
    def _for_me(msg) -> bool:
        return (msg.target_system, msg.target_component) == BRIDGE_ID

    # ------------------------------------------------------------------ UDP side
    def _handle_udp(self, msg, link, addr) -> None:
        name = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, VEHICLE_ID.sysid):
            return
        for_us = getattr(msg, "target_component", 0) in (0, VEHICLE_ID.compid)
        if msg.unsigned_local and name != "SETUP_SIGNING":
            return  # only SETUP_SIGNING may pass a signing link unsigned (links.py)
        if name != "HEARTBEAT" or msg.type == mav.MAV_TYPE_GCS:  # not a probe's heartbeat
            self.client_pace.heard((link.name, addr), time.monotonic())
        if name == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS and self.datalink.heard(time.monotonic()):
                self.text(mav.MAV_SEVERITY_NOTICE, "GCS link regained")
        elif name == "PING":
            reply = pings.ping_reply(msg)
            if reply is not None:
                self.send_to(link, addr, reply)
        elif name == "TIMESYNC":
            reply = pings.timesync_reply(
                msg, self.seen.vehicle_ns(time.monotonic(), time.monotonic_ns())
            )
            if reply is not None:
                self.send_to(link, addr, reply)
        elif name == "FILE_TRANSFER_PROTOCOL":
            if for_us:
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                for payload in self.ftp.answer(msg.payload, (link.name, addr, src)):
                    self.send_to(
                        link, addr, mav.MAVLink_file_transfer_protocol_message(0, *src, payload)
                    )
        elif name == "SETUP_SIGNING":
            if for_us:
                self._setup_signing(msg, link, addr)
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            if for_us:
                self._command(msg, link, addr)
        elif name == "MISSION_SET_CURRENT":
            if for_us:
                self.vehicle.set_current(
                    msg.seq, lambda result, text="": self._text_if(result, text)
                )
        elif name.startswith("MISSION_"):
            for peer, reply in self.vehicle.missions.handle(msg, (link, addr), time.monotonic()):
                self.send_to(peer[0], peer[1], reply)
        elif name == "PARAM_REQUEST_LIST":
            for reply in self.params.list_messages():
                self.send_to(link, addr, reply)
        elif name == "PARAM_REQUEST_READ":
            reply = self.params.read(param_id(msg.param_id), msg.param_index)
            if reply is not None:
                self.send_to(link, addr, reply)
        elif name == "PARAM_SET":
            self._param_set(msg, link, addr)
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            self.vehicle.setpoint(msg, link, addr)

    def _setup_signing(self, msg, link, addr) -> None:
        """SETUP_SIGNING for this link (bridge/udp_signing.py: loopback only, stored)."""
        key = bytes(msg.secret_key)
        out = udp_signing.setup_signing(
            self.keyring, link.name, key, is_loopback(addr[0]), link.signer is not None
        )
        if out.stored is not None:
            LOG.info("%s link: signing key stored in %s", link.name, out.stored)
        if out.rekey:
            link.rekey(key)
        severity = mav.MAV_SEVERITY_WARNING if out.refused else mav.MAV_SEVERITY_INFO
        self.text(severity, out.text, link, addr, key=out.key)

    def _ack(self, link, addr, msg, result: int, text: str = "") -> None:
        self.send_to(
            link,
            addr,
            mav.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )
        if text:
            severity = (
                mav.MAV_SEVERITY_INFO
                if result == mav.MAV_RESULT_ACCEPTED
                else mav.MAV_SEVERITY_WARNING
            )
            self.text(severity, text, link, addr, key=text)

    def _text_if(self, result: int, text: str) -> None:
        """Answer of a request without an ACK message (MISSION_SET_CURRENT): a refusal's text."""
        if result != mav.MAV_RESULT_ACCEPTED and text:
            self.text(mav.MAV_SEVERITY_WARNING, text, key=text)

    def _command(self, msg, link, addr) -> None:
        key = (addr, msg.command)
        if key in self.in_progress:
            return  # a retry of a command still being carried out: its answer comes
        action = commands.translate(commands.request_of(msg), self.vehicle.view(), self.home)

        def answer(result: int | None, text: str = "") -> None:
            self.in_progress.discard(key)
            if result is None:
                result, text = mav.MAV_RESULT_FAILED, "no answer from the flight controller"
            self._ack(link, addr, msg, result, text)

        if isinstance(action, commands.Reply):
            answer(action.result, action.text)
            return
        self.in_progress.add(key)
        if isinstance(action, commands.SendMessage):
            self._send_message(action.message_id, link, addr, answer)
        elif isinstance(action, commands.SetInterval):
            answer(*self.streams.set_interval(link.name, action.message_id, action.interval_us))
        elif isinstance(action, commands.GetInterval):
            self._get_interval(action.message_id, link, addr, answer)
        else:
            self.vehicle.act(action, answer)

    def _send_message(self, message_id: int, link, addr, answer) -> None:
        msg = self._build(message_id)
        if msg is None:
            answer(
                mav.MAV_RESULT_UNSUPPORTED
                if message_id not in streams.STATE_MESSAGES
                else mav.MAV_RESULT_TEMPORARILY_REJECTED
            )
            return
        answer(mav.MAV_RESULT_ACCEPTED)
        self.send_to(link, addr, msg)

    def _get_interval(self, message_id: int, link, addr, answer) -> None:
        """GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL of this link (us; -1 off, 0 not a stream)."""
        interval_us = self.streams.interval_us(link.name, message_id)
        answer(mav.MAV_RESULT_ACCEPTED)
        self.send_to(link, addr, mav.MAVLink_message_interval_message(message_id, interval_us))

    # ------------------------------------------------------------------ params
    def _param_set(self, msg, link, addr) -> None:
        if msg.target_component not in (0, VEHICLE_ID.compid):
            return
        name = param_id(msg.param_id)
        outcome = self.params.set(name, msg.param_value, msg.param_type)
        if outcome.text:
            self.text(mav.MAV_SEVERITY_WARNING, outcome.text, link, addr)
        if outcome.reply is not None:
            self.send_to(link, addr, outcome.reply)
        if outcome.fc_command is None:
            return
        index = self.params.index(name)
        command, params = outcome.fc_command

        def done(result: int | None) -> None:
            if result == mav.MAV_RESULT_ACCEPTED:
                self.tune.fc_accepted(command, params)
            else:
                self.text(
                    mav.MAV_SEVERITY_WARNING, f"param {name}: the fc refused ({result})", link, addr
                )
            self.send_to(link, addr, self.params.value_message(index))

        self.to_fc(command, params, done)

    # ------------------------------------------------------------------ streams
    def _build(self, message_id: int):
        """The message ``message_id`` now, or None (unknown, or needs a fresh state)."""
        if message_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.vehicle.mission_current_streamed()
        status = streams.Status(
            now_s=time.monotonic(),
            wall_s=time.time(),
            mode=self.vehicle.life.reported_mode(),
            armed=self.vehicle.life.armed,
            controller_heard=self.tune.controller is not None,
            errors_comm=sum(link.bad_bytes + link.dropped for link in self.links),
            home=self.home,
            rotor_speed_max=self.settings.vehicle.rotor_speed_max,
            sw_version=self.sw_version,
            sysid=VEHICLE_ID.sysid,
        )
        return streams.build(self.seen, message_id, status)

    def _housekeeping(self, now: float) -> None:
        built: dict[str, object] = {}
        for link in self.links:
            for name in self.streams.due(link.name, now):
                if name not in built:
                    built[name] = self._build(getattr(mav, f"MAVLINK_MSG_ID_{name}"))
                if built[name] is None or self._repeats_state(link.name, name):
                    continue
                link.broadcast(link.encode(built[name]))
        for peer, reply in self.vehicle.missions.poll(now):
            self.send_to(peer[0], peer[1], reply)
        self.vehicle.poll_upload(now)
        self.pending.expire(now)
        if self.datalink.check(now, self.tune.dll_timeout_s):
            self.vehicle.datalink_lost()
        self._report_drops(now)
        self._pace_for_clients(now)
        self.vehicle.check_offboard(now)

    def _repeats_state(self, link_name: str, name: str) -> bool:
        """Whether stream ``name`` would send the same simulator state again on this link."""
        return self.streams.repeats_state(link_name, name, self.seen.poses_rx)

    def _pace_for_clients(self, now: float) -> None:
        """Lockstep with ``[lockstep] client_pace``: the simulator paced while a UDP client is
        connected (bridge/client_pace.py)."""
        if not self.settings.lockstep or self.cfg.lockstep.client_pace <= 0:
            return
        turn = self.client_pace.poll(now)
        self._pace_said(turn.answer)
        if turn.send is not None:
            self.bus.publish(
                mav.MAVLink_command_long_message(
                    *keys.SIMULATOR, mav.MAV_CMD_TANDEM_SET_PACE, 0,
                    turn.send, PACE_LEASE_S, 0, 0, 0, 0, 0,
                )
            )  # fmt: skip
        if turn.lifted:
            LOG.info("mavlink: no UDP client: the lockstep pace cap is lifted")

    def _pace_said(self, answer: PaceAnswer | None) -> None:
        """The simulator's answer to the pace cap, told to the clients (once a connection)."""
        if answer is PaceAnswer.PACED:
            pace = self.cfg.lockstep.client_pace
            self.text(mav.MAV_SEVERITY_INFO, f"lockstep: paced at {pace:g}x wall clock for clients")
        elif answer is PaceAnswer.REFUSED:
            self.text(mav.MAV_SEVERITY_WARNING, "lockstep sim not paced: faster than wall clock")

    def _report_drops(self, now: float) -> None:
        """A STATUSTEXT (and a log line) per link that dropped frames (bridge/drop_reports.py)."""
        counts = {link.name: dict(link.drops) for link in self.links}
        for name, detail in self.drops.due(now, counts):
            self.text(mav.MAV_SEVERITY_WARNING, f"{name} link dropped {detail}")
