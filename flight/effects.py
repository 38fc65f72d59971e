"""What tandem-fc's pure parts ask the shell to say: a STATUSTEXT by severity.

A part returns :class:`Text` values; the shell turns them into frames with a
:class:`Speaker` and publishes them in order. ``limited`` texts (refusals: a client retrying
must not flood the link) go out at most once per interval each, as WARNING; the
COMMAND_ACKs still answer every request.
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.textlimit import RateLimiter
from messages.dialect import mavlink as mav
from messages.statustext import StatustextIds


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


def notice(text: str) -> Text:
    return Text(mav.MAV_SEVERITY_NOTICE, text)


def warning(text: str) -> Text:
    return Text(mav.MAV_SEVERITY_WARNING, text)


class Speaker:
    """Texts into STATUSTEXT frames (chunked and numbered, messages.statustext); each
    refusal at most once per ``refusal_interval_s`` (wall s)."""

    def __init__(self, refusal_interval_s: float):
        self._ids = StatustextIds()
        self._refusals = RateLimiter(refusal_interval_s)

    def frames(self, text: Text, now_s: float) -> list | None:
        """The STATUSTEXT frames of ``text`` at ``now_s``; None: a refusal said too lately."""
        if text.limited and not self._refusals.allow(text.text, now_s):
            return None
        return self._ids.messages(text.severity, text.text)
