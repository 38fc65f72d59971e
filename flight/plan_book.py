"""Which plan answers a state: the tick's plan in sim time and the inner loop's step in it.

Pure (no transport): :class:`PlanBook` keeps the plan in effect (from ``plan_us``, sim us)
and, in real time, the next tick's plan solved before its command's time, and asks the inner
loop (flight.inner_loop.InnerLoop, or None: each tick's rotor speeds held) for the command of
each state: in lockstep the state is answered at its own time, in real time one actuator
period after it (the simulator holds a command until then).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.inner_loop import InnerLoop
from flight.rt_schedule import Command


@dataclass(frozen=True)
class Plan:
    """A tick's plan: rotor speeds ``u`` (8,) rad/s from ``apply_us`` (sim us), for state
    ``x`` (26,) there (None: not finite: held without correction until the next tick),
    planned from ``x_plan`` (the inner loop's tube nominal; None: ``x``) with the law's
    disturbance estimate (13,) (None: the law has none)."""

    apply_us: int
    x: np.ndarray | None
    u: np.ndarray
    disturbance: np.ndarray | None
    x_plan: np.ndarray | None = None


class PlanBook:
    """The plan in effect and the inner loop under it; ``actuator_us`` and ``period_us`` the
    actuator and control periods (us); ``lockstep``: the inner loop answers the state itself
    (real time: it steps its own prediction)."""

    def __init__(self, inner: InnerLoop | None, actuator_us: int, period_us: int, lockstep: bool):
        self.inner = inner
        self.actuator_us = actuator_us
        self.period_us = period_us
        self.lockstep = lockstep
        self.plan_us: int | None = None  # sim time the last tick's command took effect, us
        self.pending: Plan | None = None  # real time: a plan waiting for its apply time

    def clear(self) -> None:
        """No plan (a reset, a parked or restarted simulator)."""
        self.plan_us = self.pending = None
        if self.inner is not None:
            self.inner.clear()

    def plan_state(self, x: np.ndarray) -> np.ndarray | None:
        """The state (26,) the law plans from: the inner loop's tube nominal (None: ``x``)."""
        return None if self.inner is None else self.inner.plan_state(x)

    def u_prev(self, u_applied: np.ndarray | None, trim_u: np.ndarray) -> np.ndarray:
        """The rotor speeds (8,) rad/s the plant flew over the last period: the inner loop's
        mean when it ran, else the last tick's command ``u_applied`` (``trim_u`` before)."""
        mean = None if self.inner is None else self.inner.applied_mean()
        if mean is not None:
            return mean
        return u_applied if u_applied is not None else trim_u

    def between_ticks(self, state_us: int) -> bool:
        """Lockstep: a state inside the period of the last tick's command (answered by
        :meth:`step_command`)."""
        return self.plan_us is not None and 0 < state_us - self.plan_us < self.period_us

    def next_tick_us(self) -> int | None:
        """Lockstep: the sim time of the next control tick (a period after the last tick's
        plan), us; None before the first."""
        return None if self.plan_us is None else self.plan_us + self.period_us

    def start(self, state_us: int, plan: Plan) -> np.ndarray | None:
        """The tick that answered the state of ``state_us`` made ``plan``; a later apply
        time (real time) waits for its time. Returns the inner loop's command for the tick's
        first step when the plan starts now (None: ``plan.u`` goes out as it is)."""
        if plan.apply_us > state_us and self.plan_us is not None:
            self.pending = plan
            return None
        return self._activate(plan)

    def _activate(self, plan: Plan) -> np.ndarray | None:
        self.plan_us = plan.apply_us
        if self.inner is None:
            return None
        if plan.x is None:
            self.inner.clear()
            return None
        start = plan.x if plan.x_plan is None else plan.x_plan
        answer = plan.x if self.lockstep else None  # real time: its own steps
        return self.inner.start_tick(start, plan.u, plan.disturbance, x=answer)

    def step_command(self, state_us: int, x: np.ndarray, u_tick: np.ndarray) -> np.ndarray:
        """Lockstep, between two ticks: the inner loop's rotor speeds (8,) for state ``x`` of
        ``state_us`` (without an active inner loop, the tick's ``u_tick`` held)."""
        if self.inner is not None and self.inner.active:
            return self.inner.command(x, self._step(state_us))
        return u_tick

    def realtime_command(self, state_us: int, x: np.ndarray) -> Command | None:
        """Real time: the inner loop's command for state ``x`` of ``state_us``, one actuator
        period later, on the plan in effect then (a pending plan takes over at its time);
        None without an active plan or once its period is over (a late tick's command holds).

        The state that starts a pending plan precedes it by a period: it is compared with
        the plan it was flown on, at its own time (the new plan starts where that one's
        nominal ends); compared with the new plan's first state, it read a period of motion
        as an error at every tick."""
        assert self.inner is not None
        apply_us = state_us + self.actuator_us
        pending = self.pending
        x_ref = None
        if pending is not None and apply_us >= pending.apply_us:
            self.pending = None
            x_ref = self._planned_at(state_us)
            self._activate(pending)
        if not self.inner.active or self.plan_us is None:
            return None
        step = max(0, self._step(state_us))
        if step < self.inner.steps:
            return Command(apply_us, self.inner.command(x, step, x_ref))
        return None

    def _planned_at(self, state_us: int) -> np.ndarray | None:
        """The planned state (26,) of the plan in effect at ``state_us`` (None: none, or past
        its period)."""
        if self.inner is None or not self.inner.active or self.plan_us is None:
            return None
        step = self._step(state_us)
        return self.inner.nominal(step) if 0 <= step < self.inner.steps else None

    def _step(self, state_us: int) -> int:
        """The inner step of the plan in effect that ``state_us`` falls in (negative: before
        its start)."""
        assert self.plan_us is not None
        return (state_us - self.plan_us) // self.actuator_us
