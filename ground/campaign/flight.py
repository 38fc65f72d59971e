"""The campaign's use of the ground's flight library (:mod:`ground.flight`): a bus session on a
case's config, node liveness, a warm stack's next case (MAV_CMD_TANDEM_LOAD_CASE), the
recorder's word on a closed file, and one flight of a case's trajectory spec."""

from __future__ import annotations

import contextlib
import queue
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

from ground.flight import Session, fly
from ground.flight_result import FlightSummary
from ground.link import LinkError
from ground.trajectory_spec import TrajectorySpec
from messages import keys
from messages.announce import recorded_path_from_text
from messages.dialect import mavlink as mav
from messages.vocabulary import SimStatus

NODE_IDS = {"sim": keys.SIMULATOR, "fc": keys.FLIGHT_CONTROLLER}
REFUSAL_TEXT_WAIT_S = 1.0  # s: how long a refused LOAD_CASE's reason may trail its ack


def open_session(config: Path) -> Session:
    """A ground session on the case's private bus."""
    return Session(config)


def alive(session: Session, node: str) -> bool:
    return session.link.alive(node)


def reset_fc(session: Session) -> bool:
    """MAV_CMD_TANDEM_RESET to the fc (disarmed at once, mission and failsafes dropped);
    True when accepted."""
    try:
        return session.link.command(mav.MAV_CMD_TANDEM_RESET).accepted
    except LinkError:
        return False


def forget_vehicle(session: Session) -> None:
    """Drop what the session's link knows of the fc and the simulator (their last heartbeat,
    state and controller status): after a LOAD_CASE only the case's own count, as in a
    session opened on a freshly started stack."""
    link = session.link
    link.latest_state = link.latest_status = None
    link.heard.pop(keys.FLIGHT_CONTROLLER, None)


def wait_parked(session: Session, timeout_s: float) -> bool:
    """Wait for the case's first state (the simulator WAITING at tick 0: parked at its initial
    pose) and the fc's first heartbeat (disarmed) after :func:`forget_vehicle`."""
    link = session.link
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st, hb = link.latest_state, link.fc_heartbeat()
        parked = st is not None and st.sim_status == SimStatus.WAITING and st.tick == 0
        if parked and hb is not None and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
            return True
        time.sleep(0.002)
    return False


def load_case(session: Session, node: str, timeout_s: float) -> tuple[int | None, str]:
    """MAV_CMD_TANDEM_LOAD_CASE to ``node`` ("fc" or "sim"), sent once (a node rebuilds on
    each: no retries), and its answer: (MAV_RESULT or None when none came within
    ``timeout_s``, the node's STATUSTEXTs meanwhile joined by " | ")."""
    ident = NODE_IDS[node]
    acks: queue.Queue = queue.Queue()
    texts: list[str] = []
    shown = session.link.on_statustext

    def on_text(compid, severity, text):
        if shown is not None:
            shown(compid, severity, text)
        if compid == ident.compid:
            texts.append(text)

    session.link.on_statustext = on_text
    sub = session.bus.subscribe(["COMMAND_ACK"], lambda m, k: acks.put(m), sender=ident)
    try:
        session.bus.publish(
            mav.MAVLink_command_long_message(
                *ident, mav.MAV_CMD_TANDEM_LOAD_CASE, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                ack = acks.get(timeout=left)
            except queue.Empty:
                break
            if ack.command == mav.MAV_CMD_TANDEM_LOAD_CASE:
                # a refusal's STATUSTEXT (the config error) is sent before the ack, but Zenoh
                # orders frames per key only: it may come just after
                text_deadline = time.monotonic() + REFUSAL_TEXT_WAIT_S
                while ack.result != mav.MAV_RESULT_ACCEPTED and not texts:
                    if time.monotonic() > text_deadline:
                        break
                    time.sleep(0.01)
                return ack.result, " | ".join(texts)
        return None, " | ".join(texts)
    finally:
        sub.close()
        session.link.on_statustext = shown


def recorded_files(session: Session) -> queue.Queue:
    """A queue that receives every path the recorder says it closed (``RECORDED <path>``)
    on this session from now on."""
    closed: queue.Queue = queue.Queue()
    shown = session.link.on_statustext

    def on_text(compid, severity, text):
        if shown is not None:
            shown(compid, severity, text)
        if (path := recorded_path_from_text(compid, text)) is not None:
            closed.put(path)

    session.link.on_statustext = on_text
    return closed


def fly_case(
    session: Session,
    config: Path,
    spec: dict,
    wall_timeout_s: float,
    on_progress: Callable[[str], None] | None = None,
) -> FlightSummary:
    """Fly the case's trajectory on the running stack (the law its controller.toml names);
    the flight summary (``fly --json``'s)."""
    trajectory = TrajectorySpec.from_dict(spec["trajectory"])
    hover_at = None
    if trajectory.kind == "hover":  # hold the configured start pose (where the simulator parks)
        sim = tomllib.loads((config / "sim.toml").read_text())
        hover_at = tuple(sim["initial"]["payload_position_m"])
    traj = trajectory.build(hover_at)  # a line: built from where the payload is
    options = trajectory.options(wall_timeout_s=wall_timeout_s, preset=spec.get("preset"))
    with _flight_scope(session):
        summary, _code = fly(session, traj, options, on_progress=on_progress)
    return summary


@contextlib.contextmanager
def _flight_scope(session: Session):
    """What a flight adds to the session (its bus subscriptions, its STATUSTEXT handler) is
    removed after it: a warm stack's session flies case after case."""
    bus, link = session.bus, session.link
    added = []
    shown = link.on_statustext

    def subscribe(*args, **kwargs):
        added.append(type(bus).subscribe(bus, *args, **kwargs))
        return added[-1]

    bus.subscribe = subscribe  # type: ignore[method-assign]
    try:
        yield
    finally:
        del bus.subscribe
        link.on_statustext = shown
        for sub in added:
            sub.close()
