"""Zenoh key expressions and node identities: one key per sender and message kind.

Key scheme: ``tandem/<sysid>/<compid>/<MESSAGE_NAME>``, e.g. ``tandem/1/1/HEARTBEAT``.
A subscriber selects by message name from any sender (``tandem/*/*/NAME``), by
sender (``tandem/1/25/*``) or both.

A frame addressed to one node (the lockstep exchange between tandem-sim and tandem-fc, as
PX4's simulator link is a point-to-point one) goes on
``tandem/<sysid>/<compid>/<MESSAGE_NAME>/to/<sysid>/<compid>``: the three-chunk selectors
above do not match it, so only the addressee's ``addressed_selector`` takes it in.
"""

from __future__ import annotations

from typing import NamedTuple

from messages.dialect import mavlink

PREFIX = "tandem"
ADDRESSED = "to"  # the chunk that starts an addressed key's addressee


class NodeId(NamedTuple):
    """A MAVLink sender identity."""

    sysid: int
    compid: int


FLIGHT_CONTROLLER = NodeId(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
"""The flight controller: the vehicle's autopilot, 1/1."""
SIMULATOR = NodeId(1, mavlink.MAV_COMP_ID_USER1)
"""The simulator: part of vehicle system 1, privately managed component 25 (MAV_COMP_ID_USER1)."""
GROUND_STATION = NodeId(255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
"""The ground station CLI: the conventional GCS system 255, component 190."""
RECORDER = NodeId(255, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
"""The telemetry recorder: a companion process of the GCS system 255, component 191."""
MAVLINK_BRIDGE = NodeId(255, 240)
"""tandem-mavlink, the bridge to UDP MAVLink clients (QGroundControl's own 255/190 would
collide with tandem-gcs); a ground station in the role table."""


def key(sysid: int, compid: int, name: str, to: tuple[int, int] | None = None) -> str:
    """The key a sender (sysid, compid) publishes message ``name`` on (addressed ``to`` one
    node: that node's key of it)."""
    k = f"{PREFIX}/{int(sysid)}/{int(compid)}/{name}"
    return k if to is None else f"{k}/{ADDRESSED}/{int(to[0])}/{int(to[1])}"


def addressed_selector(to: tuple[int, int], name: str | None = None) -> str:
    """Key expression matching every frame addressed to ``to`` (of message ``name``)."""
    return f"{selector(name)}/{ADDRESSED}/{int(to[0])}/{int(to[1])}"


def selector(name: str | None = None, sender: tuple[int, int] | None = None) -> str:
    """Key expression matching message ``name`` (None: any) from ``sender`` (None: any)."""
    ids = "*/*" if sender is None else f"{int(sender[0])}/{int(sender[1])}"
    return f"{PREFIX}/{ids}/{'*' if name is None else name}"


def parse_key(k: str) -> tuple[int, int, str]:
    """(sysid, compid, MESSAGE_NAME) of a concrete key, addressed or not; ValueError if it is
    not one."""
    parts = str(k).split("/")
    if len(parts) == 7 and parts[4] == ADDRESSED and parts[5].isdigit() and parts[6].isdigit():
        parts = parts[:4]
    if len(parts) != 4 or parts[0] != PREFIX or not parts[1].isdigit() or not parts[2].isdigit():
        raise ValueError(f"not a tandem message key: {k!r}")
    return int(parts[1]), int(parts[2]), parts[3]
