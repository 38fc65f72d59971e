"""When the flight controller answers, in both clocks; pure (no transport, no wall clock read).

Lockstep (:func:`lockstep_answer`): one tick per new state, a re-sent answer when the paused
sim still waits for it. Real time (:class:`CommandSchedule`): every command is stamped with the
sim time it takes effect at, on the control-period grid, at least ``min_lead_us`` after the
state it answers (the sim holds it until then); the controller solves for the state predicted
at that time (:meth:`CommandSchedule.predict_to`, replaying the commands the sim holds, with
the law's own prediction model when it has one: the offset-free MPC's includes its disturbance
estimate), so latency jitter below the lead does not change the flight. :func:`advance_timer` is the
schedule-anchored 5 Hz timer (next += period, overruns counted). Sim times are integer
microseconds, wall times seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from messages.dialect import mavlink as mav

#: ``predict(x (26,), u (8,) rad/s, duration_s) -> x`` with the rotor speeds held
Predictor = Callable[[np.ndarray, np.ndarray, float], np.ndarray]

SENT_MEMORY_US = 10**6  # commands older than this before the newest state are forgotten
HELD_KEPT = 256  # held commands kept before those past SENT_MEMORY_US are dropped
FIRST_STATE_INTERVAL_S = 0.02  # assumed spacing of published states until two are seen


def lockstep_answer(
    state_us: int,
    sim_status: int,
    answered_us: int | None,
    last_tick_us: int | None,
    armed: bool,
) -> str | None:
    """What to do with a lockstep state: "tick" (solve and answer it), "resend" (the answer
    to it was lost: the paused sim waits for it) or None (nothing)."""
    if state_us != answered_us:
        # a new state, or a re-published one that now needs an answer (armed since)
        return "tick" if state_us != last_tick_us or armed else None
    if sim_status == mav.TANDEM_SIM_STATUS_PAUSED and armed:
        return "resend"
    return None


def advance_timer(
    next_tick_s: float, now_s: float, period_s: float, rephase_at_s: float | None = None
) -> tuple[float, int]:
    """The next tick time after the tick due at ``next_tick_s`` (``rephase_at_s`` instead of
    ``next_tick_s + period_s`` when the tick re-anchored the timer), and how many ticks were
    missed when that time has already passed at ``now_s`` (re-anchored after the miss)."""
    next_tick_s = next_tick_s + period_s if rephase_at_s is None else rephase_at_s
    if now_s > next_tick_s:
        skipped = int((now_s - next_tick_s) // period_s) + 1
        return next_tick_s + skipped * period_s, skipped
    return next_tick_s, 0


@dataclass(frozen=True)
class Command:
    """Rotor speeds ``u`` (8,) rad/s to take effect at ``time_usec`` (sim us)."""

    time_usec: int
    u: np.ndarray


@dataclass(frozen=True)
class TickPlan:
    """One real-time tick: the command's sim time ``apply_us``, the wall ``deadline_s`` it is
    due by, ``missed`` deadlines (0 or 1: no grid point left the lead), and ``rephase_at_s``:
    the wall time the timer's next tick is re-anchored to (None: keep the schedule)."""

    apply_us: int
    deadline_s: float
    missed: int
    rephase_at_s: float | None


class CommandSchedule:
    """The commands sent (each a :class:`Command` at its apply time) and the real-time grid
    they sit on."""

    def __init__(self, period_s: float, min_lead_s: float, predict: Predictor):
        self.period_s, self.min_lead_s = float(period_s), float(min_lead_s)
        self.period_us = round(period_s * 1e6)
        self.min_lead_us = round(min_lead_s * 1e6)
        self.predict = predict
        self.sent: list[Command] = []  # the ticks' commands, oldest first: the grid
        # every command sent, the inner loop's too: sim time us -> the rotor speeds (8,) rad/s
        # the sim holds from then (a later one for the same time replaces it, as in the sim)
        self.held: dict[int, np.ndarray] = {}
        self.state_interval_s = FIRST_STATE_INTERVAL_S  # measured spacing of published states

    @property
    def last(self) -> Command:
        """The newest command sent; only when ``sent``."""
        return self.sent[-1]

    def clear(self) -> None:
        self.sent.clear()
        self.held.clear()

    def observe_state(self, state_us: int, previous_us: int | None) -> None:
        """Measure the state spacing (capped at one period) from consecutive state times."""
        if previous_us is not None and state_us > previous_us:
            self.state_interval_s = min((state_us - previous_us) * 1e-6, self.period_s)

    def hold(self, command: Command) -> None:
        """``command`` went out: the sim holds its rotor speeds from its time (what
        :meth:`predict_to` replays); those older than :data:`SENT_MEMORY_US` before it are
        forgotten."""
        self.held[command.time_usec] = command.u
        if len(self.held) > HELD_KEPT:
            oldest = command.time_usec - SENT_MEMORY_US
            self.held = {t: u for t, u in self.held.items() if t >= oldest}

    def record(self, apply_us: int, u: np.ndarray, state_us: int) -> None:
        """A command sent for ``apply_us``, answering the state of ``state_us`` (held from
        then, until one sent for the same time replaces it)."""
        self.sent = [c for c in self.sent if c.time_usec >= state_us - SENT_MEMORY_US]
        self.sent.append(Command(apply_us, u))
        self.hold(self.sent[-1])

    def plan(self, state_us: int, t_rx_s: float, sim_waiting: bool, armed: bool) -> TickPlan:
        """When the command answering the state of ``state_us`` (received at wall ``t_rx_s``)
        takes effect. The first command (sim waiting, or none sent) starts the physics at once.
        Otherwise one command per period, each taking over from the last; if the state is too
        recent for that (the sim fell behind the wall clock), the next period that leaves the
        minimum lead: the last command then holds longer (a missed deadline). If the lead grew
        by a sim stall, the earliest grid point is taken again (it replaces the one held)."""
        period_us = self.period_us
        rephase, missed = False, 0
        if sim_waiting or not self.sent:
            apply_us = state_us
            deadline = t_rx_s + self.period_s
            rephase = armed
        else:
            earliest = state_us + self.min_lead_us
            apply_us = self.last.time_usec + period_us
            if apply_us < earliest:
                apply_us += -(-(earliest - apply_us) // period_us) * period_us
                missed = 1
                rephase = True
            elif apply_us - earliest >= period_us + round(self.state_interval_s * 1e6):
                apply_us -= ((apply_us - earliest) // period_us) * period_us
                rephase = True
            deadline = t_rx_s + (apply_us - state_us) * 1e-6
        rephase_at = None
        if rephase:
            # tick when the sim is one minimum lead (plus a state interval) before the next
            # command's time
            lead = self.min_lead_s + self.state_interval_s
            rephase_at = t_rx_s + (apply_us + period_us - state_us) * 1e-6 - lead
        return TickPlan(apply_us, deadline, missed, rephase_at)

    def predict_to(
        self, x: np.ndarray, t_from_us: int, t_to_us: int, predict: Predictor | None = None
    ) -> np.ndarray:
        """State at ``t_to_us`` from ``x`` at ``t_from_us``, replaying the rotor speeds the
        sim holds: every command already sent (:meth:`hold`: the inner loop's too), each
        from its application time. ``predict``:
        the law's own prediction model (``ControlLaw.predictor``; the offset-free MPC's has
        its disturbance estimate: a nominal prediction biases the state it solves for by the
        disturbance's effect over the lead, a steady offset); None: the schedule's."""
        predict = predict or self.predict
        held = sorted(self.held.items())
        u = held[0][1]
        for time_us, held_u in held:
            if time_us <= t_from_us:
                u = held_u
        t = t_from_us
        for time_us, held_u in held:
            if t < time_us < t_to_us:
                x = predict(x, u, (time_us - t) * 1e-6)
                t, u = time_us, held_u
        return predict(x, u, (t_to_us - t) * 1e-6) if t_to_us > t else x
