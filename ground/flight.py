"""The flight protocol as a library: upload, start, follow, end, summarize (no printing).

``fly(session, trajectory, options) -> (summary, exit code)`` is what ``tandem-gcs fly`` /
``demo``, ``compare`` and the campaign runner call. The end of a flight is decided by one rule
(:class:`ground.summary.FlightWindow`) and summarized by one function
(:func:`ground.summary.flight_summary`), the same ones ``report`` applies to a recording.

Exit codes (the CLI returns them): ``EXIT_OK`` 0 flight completed / command accepted,
``EXIT_DIVERGED`` = ``EXIT_DEGRADED`` = ``EXIT_REFUSED`` 1 (the flight diverged, ended
outside config/limits.toml's tracking limits, or the vehicle refused),
``EXIT_USAGE`` 2 (bad input), ``EXIT_NO_LINK`` 3 (no tandem-fc heard, no answer).
Errors are raised as :class:`UsageError`, :class:`Refused` and :class:`NoLink`, each carrying
its exit code.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from common.bounds import load_bounds
from common.reach import load_reach
from common.timing import load_timing
from ground.checks import CheckError, mission_waypoints
from ground.flight_result import FlightSummary, Result
from ground.limits import load_limits
from ground.link import MISSION_RESULT_NAMES, CommandOutcome, GroundLink, LinkError
from ground.summary import FlightWindow, TickRow, TruthTrack, flight_summary
from ground.trajectories import Blended, Line
from messages import keys
from messages.announce import REPLY_TIMEOUT_S, announcement_text, recording_path_from_text
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import CONTROLLER_IDS, CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.mission import encode_waypoints
from messages.state import decode_sim_state_columns
from messages.statustext import statustext_messages
from messages.truth import SAMPLES_PER_MESSAGE
from messages.vocabulary import Mode, SimStatus

EXIT_OK = 0
EXIT_DIVERGED = 1  # the flight diverged
EXIT_DEGRADED = 1  # the flight completed outside its tracking limits (config/limits.toml)
EXIT_INTERRUPTED = 1  # the mission did not run to its end (mode changed, replaced, recording cut)
EXIT_REFUSED = 1  # the vehicle refused a command, the mission or its start
EXIT_USAGE = 2
EXIT_NO_LINK = 3
RESULT_EXITS = {
    Result.DIVERGED: EXIT_DIVERGED,
    Result.DEGRADED: EXIT_DEGRADED,
    Result.INTERRUPTED: EXIT_INTERRUPTED,
}  # a flight's exit code by its result (EXIT_OK for the others)
WAYPOINT_SPACING_S = 0.1
# A new session hears a node only once Zenoh has opened a TLS link to it, which under load can
# take seconds (3 of 6 fresh one-off gcs containers at load ~3 had not heard the fc after 5 s,
# 2026-12-22, when compose still linked through the router). A missing node costs this long
# before exit 3.
CONNECT_TIMEOUT_S = 20.0
DIVERGENCE_TEXT_WAIT_S = 2.0  # for the simulator's DIVERGED statustext (the reason)
REFUSAL_TEXT_WAIT_S = 2.0  # for the fc's reason after a MISSION_ACK that refused the upload
MISSION_REFUSED_TEXT = "fc: mission refused: "  # (flight/node.py)
MIN_WALL_TIMEOUT_S = 60.0
# An arm TEMPORARILY_REJECTED (the fc has not had its first simulator state yet: a node just
# built, e.g. a warm campaign case's) is asked again this often, for at most this long
ARM_RETRY_S, ARM_RETRY_FOR_S = 0.02, 2.0
NODE_LOST_S = 3.0  # a node whose heartbeat (1 Hz) is not heard this long is lost
LOST_TEXT = "stack: node lost: "  # tandem-gcs up's STATUSTEXT when a node of its stack died
NODE_SILENT_S = 5.0  # wall s without a controller tick during a flight: the fc is silent
WALL_TIMEOUT_PER_SIM_S = 10.0
# After a flight's end its last states and truth samples are waited for by FlightEnd's rule,
# which returns as soon as they are heard (~0.01 s); this is its fallback, reached only when
# a stream never gets there (a node died) or a node stalls. It was 0.2 s: CI at d35c195 once
# summed 981 of a flight's 991 truth samples, the kept ones contiguous at 50 Hz, so the cut
# was at an end of the flight, and the start had 1.1 s of margin: a stall at the end.
END_STREAMS_WAIT_S = 2.0

# The per-tick streams the ground only follows and summarizes reach a session in blocks
# (messages.bus poll): one thread wake-up per STREAM_POLL_S instead of one per frame; commands,
# acks, heartbeats and the mission protocol still arrive per frame. The end of a flight is
# seen up to STREAM_POLL_S late (in its wall time).
STREAMS = ("TANDEM_SIM_STATE", "TANDEM_CONTROLLER_STATUS", "TANDEM_TRUTH_SAMPLES")
STREAM_POLL_S = 0.01

TextHandler = Callable[[int, int, str], None]  # (sender compid, severity, text)


class FlightError(Exception):
    """A flight or command that could not be carried out; ``exit_code`` says why."""

    exit_code = EXIT_USAGE


class UsageError(FlightError):
    """Bad input from the user (exit 2)."""

    exit_code = EXIT_USAGE


class Refused(FlightError):
    """The vehicle refused (exit 1)."""

    exit_code = EXIT_REFUSED


class NoLink(FlightError):
    """No tandem-fc heard, or no answer (exit 3)."""

    exit_code = EXIT_NO_LINK


class Session:
    """A ground bus session and its :class:`GroundLink` (context manager).

    ``config_dir``: the config directory (None: the project's); ``connect``: Zenoh endpoints
    replacing bus.toml's; ``drop``/``drop_seed``: simulated link loss (tests);
    ``heartbeat``: send the GCS heartbeat; ``on_text(compid, severity, text)``: STATUSTEXT;
    ``identity``: the (sysid, compid) the session signs and opens Zenoh TLS as (the ground
    station's; a node's own for a listen-only healthcheck inside that node's container);
    ``wait_peers``: :class:`~messages.bus.Bus`'s (False: open at once, for a session that
    waits for heartbeats anyway).
    """

    def __init__(
        self,
        config_dir: str | Path | None = None,
        connect: tuple[str, ...] | None = None,
        drop: float = 0.0,
        drop_seed: int = 0,
        heartbeat: bool = True,
        on_text: TextHandler | None = None,
        identity: tuple[int, int] = keys.GROUND_STATION,
        listen: tuple[str, ...] | None = None,
        wait_peers: bool = True,
    ):
        self.config_dir = config_dir
        cfg = load_bus_config(config_dir)
        if connect:
            cfg = cfg.with_endpoints(connect=tuple(connect))
        if listen is not None:
            cfg = cfg.with_endpoints(listen=tuple(listen))
        if drop:
            cfg = cfg.with_faults(drop, drop_seed)
        self.endpoints = ", ".join(cfg.connect) or "(none)"
        self.bus = Bus(
            cfg, Codec(*identity), poll_s=STREAM_POLL_S, polled=STREAMS, wait_peers=wait_peers
        )
        self.link = GroundLink(self.bus, send_heartbeat=heartbeat, on_statustext=on_text)

    def require_fc(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        if not self.link.wait_for("fc", timeout_s):
            raise NoLink(f"no tandem-fc heard on {self.endpoints} within {timeout_s:.0f} s")

    def close(self, linger: bool = True) -> None:
        """``linger=False``: what it sent was answered (:meth:`Bus.close`)."""
        self.link.close()
        self.bus.close(linger)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def command(link: GroundLink, command_id: int, *params: float) -> CommandOutcome:
    """COMMAND_LONG with its ack; NoLink when none comes."""
    try:
        return link.command(command_id, *params)
    except LinkError as exc:
        raise NoLink(str(exc)) from None


def controller_name(link: GroundLink) -> str:
    """The control law the latest controller status names ("?" before one is heard)."""
    status = link.latest_status
    return CONTROLLER_NAMES.get(status.controller, "?") if status is not None else "?"


DEFAULT_BLEND_S = 5.0  # s, fly's blend-in from where the payload is


@dataclass(frozen=True)
class FlightOptions:
    """How to fly a trajectory.

    ``trajectory``: its name for the summary and the recorder (spiral, figure8, line, csv...);
    ``blend_s``: quintic blend-in from the payload's position, s (None: start where the
    trajectory starts, the paper's step start); ``blend_fits``: a blend the vehicle cannot
    fly (a far start: e.g. the end of the last spiral, 3 m up) is lengthened in steps
    (:data:`BLEND_STRETCH`) until it can, rather than refused (``fly`` without ``--blend``);
    ``line_to``: fly a straight line from the payload to this point (m, z up) at
    ``line_speed_m_s`` instead of ``trajectory``;
    ``controller``: switch to this law first (None: keep the vehicle's); ``timeout_s``: wait
    for the vehicle; ``wall_timeout_s``: give up after this (None: max(60 s, 10 x duration));
    ``preset``: the preset the stack flies (tandem-fc --preset), for limits.toml's verdict.
    """

    trajectory: str
    blend_s: float | None = DEFAULT_BLEND_S
    blend_fits: bool = False
    controller: str | None = None
    line_to: tuple[float, float, float] | None = None
    line_speed_m_s: float = 0.2
    timeout_s: float = CONNECT_TIMEOUT_S
    wall_timeout_s: float | None = None
    preset: str | None = None


PROGRESS_QUIET_END_S = 1.0  # no progress line this close to the mission's end, s
BLEND_STRETCH = (1.0, 1.5, 2.0, 3.0, 4.0)  # blend lengths tried, x the asked one (blend_fits)


def _checked_mission(traj, start, blend_s, fit: bool, limits, fence):
    """(the trajectory flown, its blend s or None, its checked waypoints (times, positions,
    velocities)): ``traj`` blended in from ``start`` over ``blend_s`` (None: as it is; with
    ``fit`` the first of its :data:`BLEND_STRETCH` multiples within the trajectory's duration)
    whose mission passes the wire and reach checks; UsageError with the first try's reason
    when none does."""
    tries = [blend_s]
    if fit and blend_s is not None:
        tries += [blend_s * k for k in BLEND_STRETCH[1:] if blend_s * k <= traj.duration_s]
    first_error = None
    for b in tries:
        flown = traj if b is None else Blended(traj, tuple(start), blend_s=b)
        try:
            return flown, b, mission_waypoints(flown, WAYPOINT_SPACING_S, limits, fence, start)
        except CheckError as exc:
            first_error = first_error or exc
    raise UsageError(str(first_error)) from None


def fly(
    session: Session,
    traj,
    options: FlightOptions,
    recording: str | None = None,
    on_progress: Callable[[str], None] | None = None,
    on_heard: Callable[[], None] | None = None,
) -> tuple[FlightSummary, int]:
    """Upload, start and follow one flight of ``traj`` (a :mod:`ground.trajectories` object;
    ignored with ``options.line_to``); returns (summary, EXIT_OK, EXIT_DIVERGED or EXIT_DEGRADED).

    Raises UsageError (bad trajectory), Refused (the vehicle refused the controller, the
    mission or its start, or reports a diverged flight), NoLink. ``recording``: the file to
    name when no recorder answers; ``on_progress(text)``: progress lines; ``on_heard()``:
    called once the flight's last frames are heard, before its summary is computed from
    them (``demo`` starts its stack's stop there: the summary needs nothing more).
    """
    progress = on_progress or (lambda text: None)
    link = session.link
    session.require_fc(options.timeout_s)
    first = link.wait_state(options.timeout_s)
    if first is None:
        raise NoLink(f"no tandem-sim state heard on {session.endpoints}: {_why_silent(session)}")
    if first.sim_status == SimStatus.DIVERGED:
        raise Refused("the simulator reports a diverged flight: restart the stack first")
    start = np.asarray(first.payload_pos, dtype=float)
    if options.line_to is not None:
        (x, y, z), (tx, ty, tz) = start, options.line_to
        traj = Line((x, y, z), (tx, ty, tz), options.line_speed_m_s)
    min_mission_s = 2 * load_timing(session.config_dir).control_period_s  # else no tick
    if traj.duration_s < min_mission_s:
        raise UsageError(
            f"the trajectory lasts {traj.duration_s:.3g} s: missions last >= {min_mission_s} s "
            "(two control periods)"
        )
    limits, fence = load_reach(session.config_dir)
    # the wire's limits and the vehicle's reach, before anything is sent
    blend_s = None if options.line_to is not None else options.blend_s
    traj, blend_s, (times, pos, vel) = _checked_mission(
        traj, start, blend_s, options.blend_fits, limits, fence
    )
    if blend_s is not None and blend_s != options.blend_s:
        progress(
            f"blend-in lengthened to {blend_s:g} s: {options.blend_s:g} s from here needs more "
            "than the vehicle's reach (reach.toml)"
        )
        options = replace(options, blend_s=blend_s)
    _upload(link, times, pos, vel, traj.duration_s, progress)

    states: dict[int, object] = {}  # time_usec -> TANDEM_SIM_STATE
    truth = TruthTrack()  # the simulator's truth samples (>= 50 Hz), for the metrics
    window = FlightWindow()
    done = threading.Event()
    reason: list[str] = []
    lost: list[str] = []  # what tandem-gcs up said of a node of its stack that died
    divergence_text = threading.Event()

    heard = FlightEnd()

    def on_state(msg, key):
        states[msg.time_usec] = msg
        heard.on_state(msg.time_usec)
        if window.on_state(msg.time_usec, msg.sim_status):
            done.set()

    def on_truth(msg, key):
        truth.add(msg)
        heard.on_truth(msg)

    def on_status(msg, key):
        ended = window.on_tick(TickRow.of(msg))
        heard.on_status(msg.time_usec)  # (after: a tick heard is in the window)
        if ended:
            done.set()
        elif msg.mode == Mode.MISSION and len(window.ticks) % 25 == 0:
            t = (msg.time_usec - window.ticks[0].time_usec) * 1e-6
            if traj.duration_s - t < PROGRESS_QUIET_END_S:
                return  # the end is at hand: its summary follows (a line now could come after
                # the fc's "MISSION complete", which is not polled)
            wall = time.monotonic() - started[0] if started else 0.0
            eta = wall / t * (traj.duration_s - t) if t > 0 and wall > 0 else float("nan")
            progress(
                f"  t = {t:5.1f} / {traj.duration_s:.1f} s, wall {wall:.0f} s, ETA {eta:.0f} s"
            )

    started: list[float] = []  # the start command's wall time (progress: elapsed, ETA)
    recorded: queue.Queue = queue.Queue()  # the recorder's answer to the flight announcement
    shown = link.on_statustext

    def on_text(compid, severity, text):
        if shown is not None:
            shown(compid, severity, text)
        if (path := recording_path_from_text(compid, text)) is not None:
            recorded.put(path)
        if compid == keys.GROUND_STATION.compid and text.startswith(LOST_TEXT):
            lost.append(text.removeprefix(LOST_TEXT))
        if text.startswith("DIVERGED"):
            reason.append(text.split(": ", 1)[-1])
            divergence_text.set()

    link.on_statustext = on_text
    subscriptions = [
        session.bus.subscribe(["TANDEM_SIM_STATE"], on_state, sender=keys.SIMULATOR),
        session.bus.subscribe(["TANDEM_TRUTH_SAMPLES"], on_truth, sender=keys.SIMULATOR),
        session.bus.subscribe(
            ["TANDEM_CONTROLLER_STATUS"], on_status, sender=keys.FLIGHT_CONTROLLER
        ),
    ]
    try:
        if options.controller:
            outcome = command(
                link, mav.MAV_CMD_TANDEM_SET_CONTROLLER, CONTROLLER_IDS[options.controller]
            )
            if not outcome.accepted:
                raise Refused(f"controller {options.controller} refused: {outcome.name}")
        recording = _announce_flight(session, options, traj, recorded, progress) or recording
        wall0 = time.monotonic()  # the flight's wall time runs from its start command
        started.append(wall0)
        _start(link)
        limit = options.wall_timeout_s or max(
            MIN_WALL_TIMEOUT_S, WALL_TIMEOUT_PER_SIM_S * traj.duration_s
        )
        _follow(link, done, window, limit, lost)
        wall_s = time.monotonic() - wall0
        # the flight's last ticks, states and truth samples
        heard.wait(window, END_STREAMS_WAIT_S, load_timing(session.config_dir).control_period_s)
        if window.diverged_us is not None:
            divergence_text.wait(DIVERGENCE_TEXT_WAIT_S)
        for subscription in subscriptions:  # the summary reads what they fill: no more of it
            subscription.close()  # (the hold after the flight goes on sending states)
        if on_heard is not None:
            on_heard()
        summary = flight_summary(
            window,
            decode_sim_state_columns(list(states.values())),
            reason=reason[0] if reason else None,
            trajectory=options.trajectory,
            controller=options.controller or controller_name(link),
            duration_s=traj.duration_s,
            bounds=load_bounds(session.config_dir),
            wall_s=wall_s,
            recording=recording,
            truth=truth,
            limits=load_limits(session.config_dir, options.preset),
            period_s=load_timing(session.config_dir).control_period_s,
        )
        return summary, RESULT_EXITS.get(summary.result, EXIT_OK)
    finally:  # the session may fly again: nothing of this flight stays subscribed
        for subscription in subscriptions:
            subscription.close()
        link.on_statustext = shown


class FlightEnd:
    """When a flight's summary has every frame it needs, so that its end is not a timer.

    The summary takes the MISSION ticks, and the states and truth samples from the first tick
    to ``end_us``: the last MISSION tick of a completed (or cut) flight, the divergence of a
    diverged one. Each stream comes in time order on its own key (Zenoh keeps a key's order),
    so a stream is complete up to a time once a frame at or after it is heard: the ticks once
    one in another mode came (a completed flight's end) or, diverged, one at the last control
    tick at or before the divergence (ticks every control period from the first); the states
    once one at ``end_us``; the truth samples (every ``period_us``) once the next sample would
    be past ``end_us``. A stream that never gets there (a tick the fc did not send) costs the
    whole ``listen_s`` (:data:`END_STREAMS_WAIT_S`)."""

    def __init__(self):
        self.state_us = self.truth_us = self.status_us = -1  # the newest sim time heard, us
        self.truth_period_us = 1
        self._arrived = threading.Event()

    def on_state(self, time_usec: int) -> None:
        self.state_us = max(self.state_us, int(time_usec))
        self._arrived.set()

    def on_status(self, time_usec: int) -> None:
        self.status_us = max(self.status_us, int(time_usec))
        self._arrived.set()

    def on_truth(self, msg) -> None:
        period = max(1, int(msg.period_us))
        last = int(msg.time_usec) + (min(int(msg.count), SAMPLES_PER_MESSAGE) - 1) * period
        self.truth_us, self.truth_period_us = max(self.truth_us, last), period
        self._arrived.set()

    def complete(self, window: FlightWindow, period_us: int) -> bool:
        """Every frame the summary of ``window`` takes is heard (``period_us``: the fc's)."""
        if not window.ticks:
            return False
        last_tick = max(t.time_usec for t in window.ticks)
        end_us, ticks_done = last_tick, True  # (the tick that ended it came after them all)
        if window.diverged_us is not None:
            end_us = window.diverged_us
            first = window.ticks[0].time_usec
            due = first + (end_us - first) // period_us * period_us
            ticks_done = self.status_us >= due
        return (
            ticks_done and self.state_us >= end_us and self.truth_us + self.truth_period_us > end_us
        )

    def wait(self, window: FlightWindow, listen_s: float, period_s: float) -> None:
        """Return once :meth:`complete`, or after ``listen_s``."""
        deadline = time.monotonic() + listen_s
        period_us = round(period_s * 1e6)
        while not self.complete(window, period_us):
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._arrived.clear()
            if self.complete(window, period_us):
                return
            self._arrived.wait(min(left, STREAM_POLL_S))


def _why_silent(session: Session) -> str:
    """What this session heard of the simulator instead: its heartbeat, dropped frames."""
    heard = "its heartbeat is heard" if session.link.alive("sim") else "no heartbeat either"
    drops = ", ".join(
        f"{key} {reason} x{n}"
        for key, reasons in sorted(session.bus.drops.items())
        for reason, n in sorted(reasons.items())
    )
    return f"{heard}; frames dropped here: {drops or 'none'}"


def _follow(
    link: GroundLink,
    done: threading.Event,
    window: FlightWindow,
    limit_s: float,
    lost: list[str] | None = None,
):
    """Wait for the end of the flight; NoLink (exit 3) naming a node that died (no heartbeat
    for NODE_LOST_S) or went silent (no controller tick for NODE_SILENT_S) first. When
    ``tandem-gcs up`` said which node of its stack died (``lost``), that node is named: it
    stops the whole stack then, and the first heartbeat missed may be another node's."""
    deadline = time.monotonic() + limit_s
    last_ticks, last_change = -1, time.monotonic()
    while not done.wait(0.25):
        now = time.monotonic()
        silent = [node for node in ("fc", "sim") if link.silent_s(node) > NODE_LOST_S]
        if silent:
            if lost:
                said = lost[0]
                raise NoLink(f"{said.split(' ', 1)[0]} lost: {said} (tandem-gcs up)")
            raise NoLink(f"tandem-{silent[0]} lost: no heartbeat for {NODE_LOST_S:.0f} s")
        if len(window.ticks) != last_ticks:
            last_ticks, last_change = len(window.ticks), now
        elif now - last_change > NODE_SILENT_S:
            if lost:
                raise NoLink(f"{lost[0].split(' ', 1)[0]} lost: {lost[0]} (tandem-gcs up)")
            raise NoLink(f"tandem-fc silent: no controller tick for {NODE_SILENT_S:.0f} s")
        if now > deadline:
            raise NoLink(f"flight did not finish within {limit_s:.0f} s of wall time")


def _upload(link: GroundLink, times, pos, vel, duration_s: float, progress) -> None:
    """The mission protocol to the fc; Refused names the fc's reason (its STATUSTEXT, which
    travels on another key than the MISSION_ACK and may come after it: waited for up to
    :data:`REFUSAL_TEXT_WAIT_S`)."""
    items = encode_waypoints(times, pos, vel, *keys.FLIGHT_CONTROLLER)
    progress(f"uploading {len(items)} waypoints ({duration_s:.1f} s)")
    asked_s = time.monotonic()
    try:
        result = link.upload_mission(items)
    except LinkError as exc:
        raise NoLink(str(exc)) from None
    if result == mav.MAV_MISSION_ACCEPTED:
        return
    name = MISSION_RESULT_NAMES.get(result, result)
    why = link.wait_text(
        lambda compid, text: (
            compid == keys.FLIGHT_CONTROLLER.compid and text.startswith(MISSION_REFUSED_TEXT)
        ),
        asked_s,
        REFUSAL_TEXT_WAIT_S,
    )
    if why is None:
        raise Refused(f"mission refused: {name} (the fc gave no reason)")
    raise Refused(f"mission refused ({name}): {why.removeprefix(MISSION_REFUSED_TEXT)}")


def _start(link: GroundLink) -> None:
    """MISSION_START when armed, else select MISSION and arm (it starts on arming)."""
    hb = link.fc_heartbeat()
    if hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        outcomes = [command(link, mav.MAV_CMD_MISSION_START, 0, 0)]
    else:
        outcomes = [
            command(
                link,
                mav.MAV_CMD_DO_SET_MODE,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                Mode.MISSION,
            )
        ]
        if outcomes[0].accepted:
            outcomes.append(_arm(link))
    if not outcomes[-1].accepted:
        raise Refused(f"the vehicle refused to start the mission: {outcomes[-1].name}")


def _arm(link: GroundLink) -> CommandOutcome:
    """COMPONENT_ARM_DISARM(1), asked again while the fc answers TEMPORARILY_REJECTED (it has
    no simulator state yet) for up to :data:`ARM_RETRY_FOR_S`; the last answer."""
    deadline = time.monotonic() + ARM_RETRY_FOR_S
    while True:
        outcome = command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if outcome.result != mav.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() > deadline:
            return outcome
        time.sleep(ARM_RETRY_S)


def _announce_flight(session: Session, options: FlightOptions, traj, recorded, progress):
    """Tell the recorder (if one runs) which flight starts; the file it records to, or None."""
    if not session.link.wait_for("recorder", 1.1):
        return None
    blend = 0.0 if options.blend_s is None or options.line_to is not None else options.blend_s
    controller = options.controller or controller_name(session.link)
    text = announcement_text(options.trajectory, controller, traj.duration_s, blend)
    for msg in statustext_messages(mav.MAV_SEVERITY_INFO, text, 1):
        session.bus.publish(msg)
    try:
        return recorded.get(timeout=REPLY_TIMEOUT_S) or None
    except queue.Empty:
        progress("warning: the recorder did not name its file")
        return None
