"""A control tick's transitions before its law runs: the end of the active reference (a
mission or go-to done: HOLD; a landing done: disarmed, the simulator asked to park) and the
uploaded geofence's check (GF_ACTION on a breach). Pure: the commander and the fence change,
and the effects the shell carries out come back in order. World frame z up, m, sim s."""

from __future__ import annotations

from dataclasses import dataclass

from flight.commander import Commander
from flight.effects import info
from flight.fc_messages import park_request
from flight.fence_guard import FenceGuard, watch


@dataclass(frozen=True)
class Transitions:
    """``effects``: Text values and MAVLink frames (FENCE_STATUS, the park request) in the
    order they go out; ``motors_off``: GF_ACTION 4 cut the motors."""

    effects: tuple
    motors_off: bool


def tick_transitions(
    commander: Commander, fence: FenceGuard, home_m, payload_m, t_s: float
) -> Transitions:
    """The transitions of a tick at sim time ``t_s`` with the payload at ``payload_m`` (3,)
    and ``home_m`` (3,) the start pose (None: not known yet)."""
    effects: list = []
    change = commander.on_tick(payload_m, t_s)
    if change is not None:
        effects.append(info(f"fc: {change.text}"))
    checked = watch(fence, commander, home_m, payload_m, t_s)
    if checked.changed:
        effects.append(fence.status())
    if checked.text is not None:
        effects.append(checked.text)
    if change is not None and change.park:
        effects.append(park_request())
    return Transitions(tuple(effects), checked.motors_off)
