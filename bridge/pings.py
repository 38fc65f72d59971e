"""PING and TIMESYNC answered as PX4 answers them. Pure.

A PING addressed to everyone (target 0/0) is a request: the reply carries its ``time_usec`` and
``seq`` back to the sender. A TIMESYNC with ``tc1 = 0`` is a request: the reply has ``tc1`` = the
vehicle's clock in ns and the request's ``ts1``. The vehicle's clock is the simulator's (the
``time_boot_ms`` of the telemetry), so a client's offset estimate matches the telemetry times.
"""

from __future__ import annotations

from messages.dialect import mavlink as mav


def ping_reply(msg):
    """The PING answering ``msg``, or None (it is an answer, or addressed to someone else)."""
    if msg.target_system != 0 or msg.target_component != 0:
        return None
    return mav.MAVLink_ping_message(
        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
    )


def timesync_reply(msg, vehicle_ns: int):
    """The TIMESYNC answering ``msg`` at vehicle time ``vehicle_ns``, or None (an answer)."""
    if msg.tc1 != 0:
        return None
    return mav.MAVLink_timesync_message(vehicle_ns, msg.ts1)
