"""The role table: which sender identities may send which message kind.

A message kind is a MAVLink message name, ``HEARTBEAT/GCS`` for a HEARTBEAT whose ``type``
is MAV_TYPE_GCS (the kind that feeds the fc's GCS-loss failsafe), or
``COMMAND_LONG/<CMD>`` / ``COMMAND_INT/<CMD>`` for one command (``<CMD>`` = the MAV_CMD name
without its prefix, e.g. ``COMMAND_LONG/REQUEST_MESSAGE``). A listed specific kind decides
for its frames; otherwise the row of the message name does. Roles name
identities: ``simulator``, ``flight`` and ``recorder`` are the fixed ids of
:mod:`messages.keys`; ``ground`` is the configured list of ground-station identities
(tandem-gcs, the MAVLink bridge, ...). A kind not in the table may come from any role.
The bus applies the table to every received frame (drop reason ``role``), after the
signature proved the sender.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from messages import keys
from messages.dialect import MESSAGE_NAMES, mavlink

ROLE_NAMES = ("simulator", "flight", "recorder", "ground")
GCS_HEARTBEAT = "HEARTBEAT/GCS"
COMMAND_MESSAGES = ("COMMAND_LONG", "COMMAND_INT")
COMMAND_NAMES = {
    e.name.removeprefix("MAV_CMD_"): value for value, e in mavlink.enums["MAV_CMD"].items()
}
KINDS = (
    MESSAGE_NAMES | {GCS_HEARTBEAT} | {f"{m}/{c}" for m in COMMAND_MESSAGES for c in COMMAND_NAMES}
)
_COMMAND_KIND = {value: name for name, value in COMMAND_NAMES.items()}


def specific_kind(msg: mavlink.MAVLink_message) -> str | None:
    """The specific kind of ``msg`` (HEARTBEAT/GCS, COMMAND_LONG/<CMD>), or None."""
    name = msg.get_type()
    if name == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
        return GCS_HEARTBEAT
    if name in COMMAND_MESSAGES and msg.command in _COMMAND_KIND:
        return f"{name}/{_COMMAND_KIND[msg.command]}"
    return None


def role_members(ground_stations: Iterable[tuple[int, int]]) -> dict[str, frozenset]:
    """{role: identities} for the fixed node ids and the configured ground stations."""
    return {
        "simulator": frozenset({keys.SIMULATOR}),
        "flight": frozenset({keys.FLIGHT_CONTROLLER}),
        "recorder": frozenset({keys.RECORDER}),
        "ground": frozenset(keys.NodeId(*g) for g in ground_stations),
    }


class RoleTable:
    """``allowed(sender, msg)``: may identity ``sender`` send ``msg``?"""

    def __init__(
        self, kinds: Mapping[str, Iterable[str]], members: Mapping[str, frozenset]
    ) -> None:
        unknown = sorted(set(kinds) - KINDS)
        if unknown:
            raise ValueError(f"unknown message kinds in the role table: {unknown}")
        self.members = dict(members)
        self.identities = frozenset().union(*members.values())
        self._allowed: dict[str, frozenset] = {}
        for kind, roles in kinds.items():
            roles = list(roles)
            bad = sorted(set(roles) - set(members))
            if bad:
                raise ValueError(f"{kind}: unknown roles {bad} (known: {', '.join(members)})")
            self._allowed[kind] = frozenset().union(*(members[r] for r in roles))

    def allowed(self, sender: tuple[int, int], msg: mavlink.MAVLink_message) -> bool:
        """True if ``sender`` may send ``msg`` (a known identity and, for listed kinds, listed)."""
        if sender not in self.identities:
            return False
        specific = specific_kind(msg)
        ok = self._allowed.get(specific) if specific is not None else None
        if ok is None:
            ok = self._allowed.get(msg.get_type())
        return ok is None or sender in ok

    def senders_of(self, kind: str) -> frozenset:
        """The identities allowed to send ``kind``."""
        return self._allowed.get(kind, self.identities)
