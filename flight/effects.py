"""What tandem-fc's pure parts ask the shell to say: a STATUSTEXT by severity.

A part returns :class:`Text` values; the shell logs and publishes them in order. ``limited``
texts (refusals: a client retrying must not flood the link) go out at most once per
``REFUSAL_TEXT_INTERVAL_S`` each (flight.textlimit.RateLimiter), as WARNING.
"""

from __future__ import annotations

from dataclasses import dataclass

from messages.dialect import mavlink as mav


@dataclass(frozen=True)
class Text:
    """A STATUSTEXT: MAV_SEVERITY ``severity``, ``text`` ("fc: ..."); ``limited``: a refusal,
    rate-limited per text (its severity is then WARNING)."""

    severity: int
    text: str
    limited: bool = False


def info(text: str) -> Text:
    return Text(mav.MAV_SEVERITY_INFO, text)


def critical(text: str) -> Text:
    return Text(mav.MAV_SEVERITY_CRITICAL, text)


def refusal(text: str) -> Text:
    return Text(mav.MAV_SEVERITY_WARNING, text, limited=True)
