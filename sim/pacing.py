"""How simulator time relates to wall time, in both clocks; pure (the caller reads the clock).

Lockstep (:class:`LockstepPacer`): with a speed factor k > 0, sim time advances at most k
times as fast as the wall clock, anchored at the first command and re-anchored after a
pause (no catch-up burst); k = 0 runs as fast as commands come. Real time
(:class:`PendingCommands`): each command is held until the sim time it is stamped with, or
applied at once (and counted late) when that time has passed. Sim times in integer us.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

LATE_REPORT_EVERY = 100  # real time: report the 1st, 10th and every 100th late command


class LockstepPacer:
    def __init__(self, speed_factor: float):
        self.speed_factor = float(speed_factor)
        self._anchor: tuple[float, float] | None = None  # (wall s, sim s) pacing starts at

    def reanchor(self) -> None:
        """Forget the anchor (after a pause): the next step anchors afresh."""
        self._anchor = None

    def step_started(self, wall_s: float, sim_s: float) -> None:
        """A step starts at ``sim_s``: anchor there unless already anchored."""
        if self._anchor is None:
            self._anchor = (wall_s, sim_s)

    def delay_s(self, wall_s: float, sim_s: float) -> float:
        """Wall seconds to wait after a step ending at ``sim_s`` (0: publish at once)."""
        if self.speed_factor <= 0 or self._anchor is None:
            return 0.0
        wall0, sim0 = self._anchor
        return max(0.0, wall0 + (sim_s - sim0) / self.speed_factor - wall_s)


def late_report_due(late_count: int) -> bool:
    """Whether the ``late_count``-th late command is reported (1st, 10th, every 100th)."""
    return late_count in (1, 10) or late_count % LATE_REPORT_EVERY == 0


class PendingCommands:
    """Real time: commands (apply time us, rotor speeds (8,)) waiting for their sim time."""

    def __init__(self):
        self._pending: list[tuple[int, np.ndarray]] = []
        self.late = 0  # commands applied after their time

    def add(self, apply_us: int, rotor_speed: np.ndarray, now_us: int, first: bool) -> None:
        """Queue a command; the ``first`` (the physics is waiting) replaces all and applies now."""
        if first:
            self._pending = [(now_us, rotor_speed)]
        else:
            self._pending.append((apply_us, rotor_speed))
            self._pending.sort(key=lambda c: c[0])

    def due(self, now_us: int) -> Iterator[tuple[int, np.ndarray, bool]]:
        """Commands due at ``now_us``, in time order: (apply time us, rotor speeds, late);
        ``late`` counts each late one as it is yielded."""
        while self._pending and self._pending[0][0] <= now_us:
            apply_us, omega = self._pending.pop(0)
            late = apply_us < now_us
            self.late += late
            yield apply_us, omega, late
