"""The control laws' side of a tandem-fc tick: which law flies, how a state is answered
(a tick, a step between ticks, the last command again), the rotor command it gets and the
plan the inner loop follows under it.

Pure (no bus, no clock): a state in, a :class:`Solved` out (the command to send and what the
controller status reports); the shell sends it. Sim times in us, rotor speeds rad/s (8,),
states the paper's 26 (flight.model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.horizon import ReferenceSource, SampledReference
from flight.laws import ControlLaw
from flight.mpc import ControlResult
from flight.plan_book import Plan, PlanBook
from flight.rt_schedule import Command, CommandSchedule, lockstep_answer
from flight.state_intake import ReceivedState


@dataclass(frozen=True)
class Solved:
    """A tick's answer: the ``command`` to send (None: none), the law's ``result`` (None: not
    run) and the reference's payload position ``ref_pos_m`` (3,) m at the state's time (the
    payload's own without a reference)."""

    command: Command | None
    result: ControlResult | None
    ref_pos_m: np.ndarray


class Pilot:
    """``laws`` by name with ``controller`` flying; ``schedule`` the commands sent in sim
    time (real time: the prediction to a command's time), ``plans`` the inner loop's."""

    def __init__(
        self,
        laws: dict[str, ControlLaw],
        controller: str,
        schedule: CommandSchedule,
        plans: PlanBook,
    ):
        self.laws = laws
        self.controller = controller
        self.schedule = schedule
        self.plans = plans
        self.u_applied: np.ndarray | None = None  # the last tick's rotor speeds (8,) rad/s
        self.last_tick_us: int | None = None  # state time of the last control tick
        self.answered_us: int | None = None  # state time of the last command sent
        self.last_sent: Command | None = None
        self.measured: tuple[np.ndarray, int] | None = None  # real time: last tick's x, us
        self._predicted = False  # this tick solves for a predicted state (real time)

    @property
    def law(self) -> ControlLaw:
        return self.laws[self.controller]

    def forget(self) -> None:
        """No command sent yet (a restarted simulator, a reset): no schedule, no plan, and
        the laws start over (no disturbance estimate or linearization from the last flight)."""
        self.schedule.clear()
        self.u_applied = None
        self.measured = None
        self.plans.clear()
        for law in self.laws.values():
            law.reset()

    def forget_answers(self) -> None:
        """No state answered yet (a reset, a parked simulator: its states start over)."""
        self.answered_us = self.last_tick_us = None

    def answer(self, state_us: int, sim_status: int, armed: bool) -> str | None:
        """Lockstep: what a state of ``state_us`` gets: "tick" (solve), "step" (between two
        ticks: the inner loop's command), "resend" (the paused simulator lost the answer:
        ``last_sent`` again) or None (nothing)."""
        answer = lockstep_answer(state_us, sim_status, self.answered_us, self.last_tick_us, armed)
        if answer == "tick" and self.plans.between_ticks(state_us):
            return "step"
        return None if answer == "resend" and self.last_sent is None else answer

    def sent(self, command: Command) -> None:
        """``command`` went out (it answers the state of its time; the sim holds it from
        then)."""
        self.answered_us, self.last_sent = command.time_usec, command
        self.schedule.hold(command)

    def begin_tick(self, got: ReceivedState, apply_us: int) -> np.ndarray:
        """A control tick on ``got``: the state (26,) to solve for, ``got``'s or (real time,
        a command taking effect later) the one predicted at ``apply_us`` with the commands
        the simulator holds. Then the law's observer learns from ``got`` itself, at its own
        time, against its prediction from the last tick's state (not from the predicted one:
        :meth:`flight.laws.ControlLaw.observe`)."""
        self.last_tick_us = got.time_usec
        self._predicted = bool(apply_us > got.time_usec and self.schedule.sent and got.finite)
        if not self._predicted:
            self.measured = None
            return got.x
        law = self.law
        if self.measured is not None and law.predictor is not None:
            x_last, last_us = self.measured
            if last_us < got.time_usec:
                predicted = self.schedule.predict_to(x_last, last_us, got.time_usec, law.predictor)
                law.observe(got.x, predicted, (got.time_usec - last_us) * 1e-6)
        self.measured = (got.x, got.time_usec)
        return self.schedule.predict_to(got.x, got.time_usec, apply_us, law.predictor)

    def solve(
        self,
        x: np.ndarray,
        state_us: int,
        apply_us: int,
        armed: bool,
        reference: ReferenceSource,
        payload_m: np.ndarray,
    ) -> Solved:
        """The tick on state ``x`` (26,) of ``state_us``, its command taking effect at
        ``apply_us``: armed, the law on ``reference``; a non-finite ``x`` keeps the last
        command (without correction until the next tick); disarmed, no command."""
        law = self.law
        result, ref_now, x_plan = None, payload_m, None
        finite = bool(np.all(np.isfinite(x)))
        u = self.u_applied if not finite else None
        if finite and armed:
            sampled = SampledReference(reference)
            x_plan = self.plans.plan_state(x) if law.plans_from_tube else None
            u_prev = self.plans.u_prev(self.u_applied, law.trim_u)
            learn = not self._predicted
            result = law.control(x, sampled, apply_us * 1e-6, u_prev, x_plan=x_plan, learn=learn)
            ref_now = sampled.position(state_us * 1e-6)  # the reference at the state's time
            u = result.u
        if not armed or u is None:
            return Solved(None, result, ref_now)
        self.u_applied = u
        self.schedule.record(apply_us, u, state_us)
        plan = Plan(apply_us, x if finite else None, u, law.disturbance(), x_plan)
        first = self.plans.start(state_us, plan)
        return Solved(Command(apply_us, u if first is None else first), result, ref_now)

    def step(self, got: ReceivedState, armed: bool) -> Command | None:
        """Lockstep, a state between two ticks: the inner loop's rotor speeds for it (the
        tick's held without one); None disarmed or before the first command."""
        if not armed or self.u_applied is None:
            return None
        return Command(got.time_usec, self.plans.step_command(got.time_usec, got.x, self.u_applied))

    def last_safe(self) -> Command | None:
        """Real time, no state: the last command again, at its time (None before one)."""
        if self.u_applied is None:
            return None
        return Command(self.schedule.last.time_usec, self.u_applied)
