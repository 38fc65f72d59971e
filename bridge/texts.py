"""STATUSTEXT toward UDP clients: one frame per text.

pymavlink 2.4 hands every frame of a chunked STATUSTEXT (MAVLink 2 ``id`` / ``chunk_seq``) to
its reader as a message of its own; MAVProxy 1.8 and QGroundControl join them. A text in one
frame (at most 50 bytes, ``id`` 0) is one message in every client; a longer one is cut (the
caller logs it whole).
"""

from __future__ import annotations

import math

from messages.dialect import mavlink as mav
from messages.statustext import TEXT_LEN

TEXT_MIN_INTERVAL_S = 1.0  # the bridge's own repeated warnings at most this often


def one_frame(text: str) -> bytes:
    """``text`` as one frame's bytes (UTF-8, at most TEXT_LEN): a longer text is cut at a word
    boundary before TEXT_LEN - 3 bytes (mid-word only when no space is in its second half)
    and ends in "..."."""
    data = text.encode("utf-8")
    if len(data) <= TEXT_LEN:
        return data
    head = data[: TEXT_LEN - 3].decode("utf-8", "ignore")
    cut = head.rfind(" ")
    if cut >= TEXT_LEN // 2:
        head = head[:cut].rstrip(" :,;")
    return head.encode("utf-8") + b"..."


def statustext(severity: int, text: str):
    """The STATUSTEXT of ``text`` in one frame (id 0, chunk_seq 0)."""
    return mav.MAVLink_statustext_message(severity, one_frame(text), 0, 0)


class RepeatLimit:
    """A text of one key at most every TEXT_MIN_INTERVAL_S (monotonic s passed in)."""

    def __init__(self) -> None:
        self._last_s: dict[str, float] = {}

    def allow(self, key: str, now_s: float) -> bool:
        """Whether a text of ``key`` may go now (then counted as sent)."""
        if now_s - self._last_s.get(key, -math.inf) < TEXT_MIN_INTERVAL_S:
            return False
        self._last_s[key] = now_s
        return True
