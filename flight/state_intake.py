"""A vehicle state as tandem-fc takes it in: the record it keeps, what a new one means
before it is answered (a restarted or parked simulator), and how long the next may take.

Pure (no transport, no clock read): times are the wall seconds the shell passes in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.timing import TimingConfig
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays


@dataclass(frozen=True)
class ReceivedState:
    """A state as received: the wire's arrays ``sim``, the paper state ``x`` (26,) from them
    (the truth, or the estimate flying on sensors), received at ``t_rx_s`` (monotonic s)."""

    sim: SimStateArrays
    x: np.ndarray
    t_rx_s: float

    @property
    def time_usec(self) -> int:
        return self.sim.time_usec

    @property
    def finite(self) -> bool:
        """The state is usable (an estimate, once the estimator has one)."""
        return bool(np.all(np.isfinite(self.x)))


@dataclass(frozen=True)
class Arrival:
    """What a new state means: ``restarted`` (armed, and the simulator went back to WAITING
    at an earlier time: disarm), ``home_m`` (3,) m (parked, WAITING: the payload there is
    home, LAND's goal; None flying), ``rewound`` (parked at an earlier time than the last
    state: every command forgotten, answered afresh)."""

    restarted: bool
    home_m: np.ndarray | None
    rewound: bool


def arrival(last: ReceivedState | None, s: SimStateArrays, armed: bool) -> Arrival:
    """The meaning of state ``s`` after ``last`` (None: the first) for an fc ``armed`` or not."""
    waiting = s.sim_status == mav.TANDEM_SIM_STATUS_WAITING
    rewound = waiting and last is not None and s.time_usec < last.time_usec
    return Arrival(
        restarted=armed and rewound,
        home_m=np.array(s.payload_pos, float) if waiting else None,
        rewound=rewound,
    )


def state_clock(
    last: ReceivedState | None, timing: TimingConfig, mission: bool, announced_s: float
) -> tuple[float | None, float]:
    """(since when a state is awaited, monotonic s, None before the first; the longest gap
    between two states of a healthy simulator, s): STATE_LOST after state_timeout_ticks
    gaps. Real time: a period. Lockstep: a period at the pace the simulator keeps for this
    fc's mode (``mission`` or not), waited from the later of the last state and
    ``announced_s``, the last HEARTBEAT change (mode or arming), which the simulator answers
    at once (the state of a 4 s idle tick is not late because a mission started 1 s in)."""
    if last is None:
        return None, timing.control_period_s
    if timing.mode != "lockstep":
        return last.t_rx_s, timing.control_period_s
    return max(last.t_rx_s, announced_s), timing.lockstep_state_gap_s(mission)
