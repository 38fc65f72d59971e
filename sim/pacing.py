"""How simulator time relates to wall time, in both clocks; pure (the caller reads the clock).

Lockstep (:class:`LockstepPacer`): with a speed factor k > 0, sim time advances at most k
times as fast as the wall clock, anchored at the first command and re-anchored after a
pause (no catch-up burst) or a reset (sim time back at 0); k = 0 runs as fast as commands
come. A client's cap (:class:`PaceCap`, MAV_CMD_TANDEM_SET_PACE) makes it at most that fast
while its lease runs. Real time (:class:`PendingCommands`): each command is held until the
sim time it is stamped with, or applied at once (and counted late) when that time has passed.
Sim times in integer us.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

LATE_REPORT_EVERY = 100  # real time: report the 1st, 10th and every 100th late command


class LockstepPacer:
    def __init__(self, speed_factor: float):
        self.speed_factor = float(speed_factor)
        self.cap = 0.0  # fastest pace a client asked for (0: none)
        self._anchor: tuple[float, float] | None = None  # (wall s, sim s) pacing starts at

    @property
    def factor(self) -> float:
        """The pace in force: the slower of ``speed_factor`` and ``cap`` (0 = flat out)."""
        if self.cap <= 0:
            return self.speed_factor
        return self.cap if self.speed_factor <= 0 else min(self.speed_factor, self.cap)

    def set_cap(self, cap: float) -> None:
        """A client's cap (0: none); a change re-anchors (the new pace counts from the next step)."""
        if cap != self.cap:
            self.cap = cap
            self._anchor = None

    def reanchor(self) -> None:
        """Forget the anchor (after a pause): the next step anchors afresh."""
        self._anchor = None

    def step_started(self, wall_s: float, sim_s: float) -> None:
        """A step starts at ``sim_s``: anchor there unless already anchored, or anew when sim
        time went back (a reset parks at t = 0: an old anchor would let it run flat out)."""
        if self._anchor is None or sim_s < self._anchor[1]:
            self._anchor = (wall_s, sim_s)

    def delay_s(self, wall_s: float, sim_s: float) -> float:
        """Wall seconds to wait after a step ending at ``sim_s`` (0: publish at once)."""
        factor = self.factor
        if factor <= 0 or self._anchor is None:
            return 0.0
        wall0, sim0 = self._anchor
        return max(0.0, wall0 + (sim_s - sim0) / factor - wall_s)


class PaceCap:
    """The fastest lockstep pace a client asked for (MAV_CMD_TANDEM_SET_PACE), until its
    lease lapses: a client that dies cannot hold the simulator back."""

    def __init__(self):
        self._cap = (0.0, -np.inf)  # (pace, wall s it lapses at)

    def set(self, pace: float, lease_s: float, now_s: float) -> None:
        self._cap = (pace, now_s + lease_s)

    def pace(self, now_s: float) -> float:
        """The cap at wall time ``now_s`` (0: none, or lapsed)."""
        pace, until = self._cap
        return pace if now_s < until else 0.0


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
