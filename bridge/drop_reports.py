"""When and what to tell about the UDP links' dropped frames (pure: the caller passes the
monotonic clock in seconds and each link's counts per reason, bridge/links.py)."""

from __future__ import annotations

import math

DROPS_TEXT_S = 10.0  # s, a link's dropped frames are reported at most this often
DROPS_BATCH_S = 0.5  # s, drops this close after the first are reported together


class DropReports:
    """One report per link that dropped frames since the last: DROPS_BATCH_S after the first
    new drop (a burst is one report), at most every DROPS_TEXT_S."""

    def __init__(self) -> None:
        self._reported: dict[str, int] = {}  # "link:reason" -> count reported
        self._text_s = -math.inf
        self._seen_s: float | None = None  # first drop not reported yet

    def due(self, now_s: float, drops: dict[str, dict[str, int]]) -> list[tuple[str, str]]:
        """``drops``: link name -> reason -> count so far; returns (link, "N reason, ...")."""
        total = sum(sum(counts.values()) for counts in drops.values())
        if total == sum(self._reported.values()):
            return []
        if self._seen_s is None:
            self._seen_s = now_s
        if now_s - self._seen_s < DROPS_BATCH_S or now_s - self._text_s < DROPS_TEXT_S:
            return []
        self._seen_s = None
        out = []
        for link, counts in drops.items():
            new = {r: n - self._reported.get(f"{link}:{r}", 0) for r, n in counts.items()}
            if not any(new.values()):
                continue
            self._text_s = now_s
            for reason, count in counts.items():
                self._reported[f"{link}:{reason}"] = count
            out.append((link, ", ".join(f"{n} {r}" for r, n in new.items() if n)))
        return out
