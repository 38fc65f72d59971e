"""The ground station's link to the vehicle: heartbeats, commands with acks, mission upload.

``GroundLink`` subscribes to what the ground needs, remembers the latest of each, sends the
GCS HEARTBEAT at 1 Hz from a background thread and offers blocking request/response
helpers with timeouts and retries (COMMAND_LONG -> COMMAND_ACK; the mission protocol).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from messages import keys
from messages.dialect import mavlink as mav
from messages.statustext import StatustextAssembler

NODE_IDS = {
    "fc": keys.FLIGHT_CONTROLLER,
    "sim": keys.SIMULATOR,
    "recorder": keys.RECORDER,
}
RESULT_NAMES = {
    getattr(mav, name): name.removeprefix("MAV_RESULT_")
    for name in dir(mav)
    if name.startswith("MAV_RESULT_") and isinstance(getattr(mav, name), int)
}
MISSION_RESULT_NAMES = {
    getattr(mav, name): name.removeprefix("MAV_MISSION_")
    for name in dir(mav)
    if name.startswith("MAV_MISSION_")
    and not name.startswith("MAV_MISSION_TYPE")
    and isinstance(getattr(mav, name), int)
}
TEXTS_KEPT = 64  # the latest whole STATUSTEXTs a link keeps for :meth:`GroundLink.wait_text`


class LinkError(RuntimeError):
    """No answer from the vehicle (after retries)."""


@dataclass(frozen=True)
class CommandOutcome:
    result: int

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_RESULT_ACCEPTED

    @property
    def name(self) -> str:
        return RESULT_NAMES.get(self.result, str(self.result))


class GroundLink:
    """Talks to tandem-fc (sysid 1, comp 1) over a :class:`messages.bus.Bus`."""

    def __init__(self, bus, send_heartbeat: bool = True, on_statustext=None):
        self.bus = bus
        self.target = keys.FLIGHT_CONTROLLER
        self.heard: dict[tuple[int, int], tuple[float, object]] = {}  # sender -> (wall, HEARTBEAT)
        self._listening_since = time.monotonic()  # wall s (monotonic) the link began to listen
        self.latest_state = None
        self.latest_status = None
        self.on_statustext = on_statustext
        self._texts = StatustextAssembler()
        self._recent_texts: deque = deque(maxlen=TEXTS_KEPT)  # (wall s, compid, text)
        self._text_heard = threading.Condition()
        self._acks: queue.Queue = queue.Queue()
        self._mission: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        bus.subscribe(["HEARTBEAT"], self._on_heartbeat)
        if bus.may_receive("TANDEM_SIM_STATE"):  # (a session as the fc, e.g. ping --as fc)
            bus.subscribe(["TANDEM_SIM_STATE"], self._on_state, sender=keys.SIMULATOR)
        bus.subscribe(["TANDEM_CONTROLLER_STATUS"], self._on_status, sender=self.target)
        bus.subscribe(["COMMAND_ACK"], lambda m, k: self._acks.put(m), sender=self.target)
        bus.subscribe(
            ["MISSION_REQUEST_INT", "MISSION_ACK"], lambda m, k: self._mission.put(m), self.target
        )
        bus.subscribe(["STATUSTEXT"], self._on_statustext)
        self._beat = None
        if send_heartbeat:
            self._beat = threading.Thread(target=self._heartbeat_loop, daemon=True)
            self._beat.start()

    # ------------------------------------------------------------------ inbound
    def _on_heartbeat(self, msg, key) -> None:
        self.heard[(msg.get_srcSystem(), msg.get_srcComponent())] = (time.monotonic(), msg)

    def _on_state(self, msg, key) -> None:
        self.latest_state = msg

    def _on_status(self, msg, key) -> None:
        self.latest_status = msg

    def _on_statustext(self, msg, key) -> None:
        text = self._texts.add(msg, (msg.get_srcSystem(), msg.get_srcComponent()))
        if text is None:
            return
        if self.on_statustext is not None:  # shown before a waiter for it goes on
            self.on_statustext(msg.get_srcComponent(), msg.severity, text)
        with self._text_heard:
            self._recent_texts.append((time.monotonic(), msg.get_srcComponent(), text))
            self._text_heard.notify_all()

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            self.bus.publish(
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
                )
            )
            self._stop.wait(1.0)

    def close(self) -> None:
        self._stop.set()
        if self._beat is not None:
            self._beat.join(timeout=2.0)

    # ------------------------------------------------------------------ queries
    def alive(self, node: str, within_s: float = 3.0) -> bool:
        """``node``'s heartbeat heard within the last ``within_s`` s (never heard: False)."""
        seen = self.heard.get(NODE_IDS[node])
        return seen is not None and time.monotonic() - seen[0] <= within_s

    def silent_s(self, node: str) -> float:
        """Wall s since ``node``'s last heartbeat, or since this link began to listen when it
        has sent none yet (a node is lost after a silence, not for being unheard at once:
        a flight can start before the simulator's first 1 Hz heartbeat reaches a new session)."""
        seen = self.heard.get(NODE_IDS[node])
        return time.monotonic() - (seen[0] if seen is not None else self._listening_since)

    def request_heartbeats(self, nodes=tuple(NODE_IDS)) -> None:
        """MAV_CMD_REQUEST_MESSAGE(HEARTBEAT) to each of ``nodes``: each answers with its drop
        counters, then its heartbeat, at once (not at its next 1 Hz beat)."""
        for node in nodes:
            self.bus.publish(
                mav.MAVLink_command_long_message(
                    *NODE_IDS[node],
                    mav.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    mav.MAVLINK_MSG_ID_HEARTBEAT,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )  # fmt: skip
            )

    def wait_for(self, node: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.alive(node):
                return True
            time.sleep(0.05)
        return False

    def fc_heartbeat(self):
        seen = self.heard.get(self.target)
        return None if seen is None else seen[1]

    def wait_text(
        self, match: Callable[[int, str], bool], since_s: float, timeout_s: float
    ) -> str | None:
        """The first whole STATUSTEXT heard at or after ``since_s`` (monotonic s) for which
        ``match(compid, text)``, waiting up to ``timeout_s`` for it; None when none came. A
        text is shown (``on_statustext``) before it is returned."""
        deadline = time.monotonic() + timeout_s
        with self._text_heard:
            while True:
                for heard_s, compid, text in self._recent_texts:
                    if heard_s >= since_s and match(compid, text):
                        return text
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._text_heard.wait(left)

    def wait_state(self, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while self.latest_state is None and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.latest_state

    # ----------------------------------------------------------------- requests
    def command(self, command: int, *params: float, timeout_s=0.5, retries=5) -> CommandOutcome:
        """COMMAND_LONG with ``params`` (up to 7), retried until a COMMAND_ACK for it arrives."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        while not self._acks.empty():
            self._acks.get_nowait()
        for confirmation in range(retries + 1):
            self.bus.publish(
                mav.MAVLink_command_long_message(
                    self.target.sysid, self.target.compid, command, confirmation, *p
                )
            )
            deadline = time.monotonic() + timeout_s
            while (left := deadline - time.monotonic()) > 0:
                try:
                    ack = self._acks.get(timeout=left)
                except queue.Empty:
                    break
                if ack.command == command:
                    return CommandOutcome(ack.result)
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def upload_mission(self, items, timeout_s=0.5, retries=8) -> int:
        """Upload MISSION_ITEM_INT ``items`` by the mission protocol; returns MAV_MISSION_RESULT.

        Re-sends MISSION_COUNT until the first request, answers every MISSION_REQUEST_INT
        with its item (the requests that arrived together with their items in one batch: a
        vehicle that asks for many at once, tandem-fc, gets them in one put), and re-sends
        the last answer if the final ACK does not come.
        """
        while not self._mission.empty():
            self._mission.get_nowait()
        count_msg = mav.MAVLink_mission_count_message(
            self.target.sysid, self.target.compid, len(items), mav.MAV_MISSION_TYPE_MISSION
        )
        last_sent = [count_msg]
        tries = 0
        self.bus.publish(count_msg)
        while True:
            try:
                replies = [self._mission.get(timeout=timeout_s)]
            except queue.Empty:
                tries += 1
                if tries > retries:
                    raise LinkError("mission upload: no answer from the vehicle") from None
                self.bus.publish_batch(last_sent)
                continue
            while not self._mission.empty():  # the rest of a block of requests
                replies.append(self._mission.get_nowait())
            tries = 0
            answers = []
            for reply in replies:
                if reply.get_type() == "MISSION_ACK":
                    return reply.type
                if reply.mission_type == mav.MAV_MISSION_TYPE_MISSION and 0 <= reply.seq < len(
                    items
                ):
                    answers.append(items[reply.seq])
            if answers:
                last_sent = answers
                self.bus.publish_batch(answers)
