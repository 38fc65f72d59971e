"""Which file each message goes into: the recorder's file rotation, pure (events in,
actions out). The shell (:mod:`recorder.node`) feeds it every message in arrival order and
carries out the actions it returns, in order; it opens, writes and closes nothing itself.

A ground station announces each flight (STATUSTEXT ``FLIGHT ...``, :mod:`messages.announce`):
the current file closes (``next_flight``) and the flight's opens, with the messages held
while no file was open; the file closes ``flight_tail_s`` after its mission ends (the fc
leaves MISSION, or the simulator diverges) or at a ground station's RESET / LOAD_CASE after
that end (a warm campaign stack's next case). Messages heard while no file is open are held
(at most ``hold_max_messages``, then they go into an idle file). With a fixed name (``--name``)
there is one file and no rotation.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from messages import keys
from messages.announce import parse_announcement
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.statustext import StatustextAssembler
from messages.vocabulary import Mode, SimStatus

NODE_NAMES = {1: "fc", 25: "sim", 190: "gcs", 191: "rec"}
Item = tuple[Any, int, float]  # (message, msg_seq, wall s): one message as heard


@dataclass(frozen=True)
class Open:
    """Open the file ``name`` (under the output folder) as the current one."""

    name: str


@dataclass(frozen=True)
class Close:
    """Close the current file (its merge then says RECORDED); ``end`` names why."""

    end: str


@dataclass(frozen=True)
class Write:
    """Log ``item`` into the current file."""

    item: Item


@dataclass(frozen=True)
class WritePlant:
    """The simulator's TANDEM_PLANT ``msg`` into the current file (static)."""

    msg: Any


@dataclass(frozen=True)
class RequestPlant:
    """Ask the simulator for its TANDEM_PLANT (it sends it once, at its start)."""


@dataclass(frozen=True)
class LogText:
    """A node's text into the current file's log, at the message (seq, wall s) carrying it."""

    text: str
    severity: int
    who: str
    seq: int
    wall_s: float


@dataclass(frozen=True)
class Announce:
    """The announced ``flight`` into the current file, at message ``seq``; RECORDING <path>."""

    flight: dict
    seq: int


Action = Open | Close | Write | WritePlant | RequestPlant | LogText | Announce


def stamp(wall_s: float) -> str:
    """A file name's UTC timestamp of wall time ``wall_s``."""
    return datetime.fromtimestamp(wall_s, UTC).strftime("%Y%m%dT%H%M%S.%fZ")


class Rotation:
    """The rotation's state: whether a file is open, the flight's phase, the held messages,
    the last controller and plant heard. ``hold_max``: messages held before they go into an
    idle file; ``tail_s``: s a file stays open after its mission ended; ``fixed``: one file
    (``--name``), no rotation."""

    def __init__(self, hold_max: int, tail_s: float, fixed: bool = False):
        self.hold_max, self.tail_s, self.fixed = hold_max, tail_s, fixed
        self.open = False
        # None, "announced", "mission", "resumed" (a dead recorder's flight), ("ended", wall)
        self.flight: str | tuple[str, float] | None = None
        self.held: list[Item] = []
        self.controller = "unknown"  # control law of the last controller status heard
        self.plant = None  # the simulator's last TANDEM_PLANT: static in every file
        self._texts = StatustextAssembler()

    def started(self, resumed: bool) -> None:
        """A file is open from the start: the fixed one, or a dead recorder's flight resumed."""
        self.open = True
        self.flight = "resumed" if resumed else None

    def heard(self, msg, seq: int, wall_s: float, now_wall_s: float) -> list[Action]:
        """One message, in arrival order (``now_wall_s``: wall time now, for an idle file's
        name)."""
        actions: list[Action] = []
        text: str | None = None
        sender: tuple[int, int] | None = None
        name = msg.get_type()
        if name == "STATUSTEXT":
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            text = self._texts.add(msg, sender)
        elif name == "TANDEM_CONTROLLER_STATUS":
            self.controller = CONTROLLER_NAMES.get(msg.controller, self.controller)
        elif name == "TANDEM_PLANT":
            self.plant = msg
            if self.open:
                actions.append(WritePlant(msg))
        if self._ends_tail(msg, name):
            actions += self._close("closed")
        announced = text is not None and sender == tuple(keys.GROUND_STATION)
        flight = parse_announcement(text) if announced and text else None
        if flight is not None and flight["controller"] not in CONTROLLER_NAMES.values():
            flight["controller"] = self.controller  # the ground did not know: the fc's last word
        if flight is not None and not self.fixed:
            actions += self._open(
                f"{stamp(wall_s)}-{flight['trajectory']}-{flight['controller']}.rrd"
            )
            self.flight = "announced"
            if self.plant is None:
                actions.append(RequestPlant())
            actions += [Write(held) for held in self.held]
            self.held = []
        if not self.open:
            self.held.append((msg, seq, wall_s))
            if len(self.held) >= self.hold_max:
                actions += self.flush_held(now_wall_s)
            return actions
        actions.append(Write((msg, seq, wall_s)))
        if text is not None and sender is not None:  # a text has its sender
            who = NODE_NAMES.get(sender[1], str(sender[1]))
            actions.append(LogText(text, msg.severity, who, seq, wall_s))
        if flight is not None:
            actions.append(Announce(flight, seq))
        self._follow_flight(msg, name, wall_s)
        return actions

    def tail_done(self, now_wall_s: float) -> list[Action]:
        """After a batch: the file whose flight ended ``tail_s`` ago closes."""
        state = self.flight
        if self.open and isinstance(state, tuple) and now_wall_s - state[1] >= self.tail_s:
            return self._close("closed")
        return []

    def flush_held(self, now_wall_s: float) -> list[Action]:
        """The held messages into an idle file (the hold is full, or the recorder stops)."""
        actions = self._open(f"{stamp(now_wall_s)}-idle.rrd")
        actions += [Write(item) for item in self.held]
        self.held = []
        return actions

    def stopped(self, now_wall_s: float) -> list[Action]:
        """The recorder stops: what is held into an idle file, the current file closed."""
        actions = self.flush_held(now_wall_s) if self.held else []
        return actions + self._close("recorder_stop")

    def _open(self, name: str) -> list[Action]:
        actions = self._close("next_flight") + [Open(name)]
        self.open = True
        return actions + ([WritePlant(self.plant)] if self.plant is not None else [])

    def _close(self, end: str) -> list[Action]:
        if not self.open:
            return []
        self.open, self.flight = False, None
        return [Close(end)]

    def _ends_tail(self, msg, name: str) -> bool:
        """A ground station's RESET or LOAD_CASE during a flight's tail (a warm campaign
        stack's next case): the flight's file closes before it."""
        return (
            name == "COMMAND_LONG"
            and isinstance(self.flight, tuple)
            and msg.get_srcComponent() == keys.GROUND_STATION.compid
            and msg.command in (mav.MAV_CMD_TANDEM_RESET, mav.MAV_CMD_TANDEM_LOAD_CASE)
        )

    def _follow_flight(self, msg, name: str, wall_s: float) -> None:
        """Mission started -> ended (mode left MISSION, or the sim diverged): close after a tail.
        A resumed file: the mission goes on (MISSION) or ended while no recorder ran."""
        state = self.flight
        if state is None or self.fixed:
            return
        if (
            name == "TANDEM_CONTROLLER_STATUS"
            and msg.get_srcComponent() == keys.FLIGHT_CONTROLLER.compid
        ):
            if msg.mode == Mode.MISSION and state in ("announced", "resumed"):
                self.flight = "mission"
            elif msg.mode != Mode.MISSION and state in ("mission", "resumed"):
                self.flight = ("ended", wall_s)
        elif name == "TANDEM_SIM_STATE" and msg.sim_status == SimStatus.DIVERGED:
            if state in ("announced", "mission", "resumed"):
                self.flight = ("ended", wall_s)
