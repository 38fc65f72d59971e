"""A per-key rate limit for repeated STATUSTEXTs (a client retrying or streaming a refused
request must not flood the link). Pure: the caller passes the clock (s, any monotonic base)."""

from __future__ import annotations

import math


class RateLimiter:
    """``allow(key, now_s)``: True at most once per ``interval_s`` for each key."""

    def __init__(self, interval_s: float):
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s}")
        self.interval_s = interval_s
        self._last: dict[str, float] = {}

    def allow(self, key: str, now_s: float) -> bool:
        if now_s - self._last.get(key, -math.inf) < self.interval_s:
            return False
        self._last[key] = now_s
        return True
