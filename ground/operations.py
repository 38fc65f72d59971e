"""The vehicle operations of the CLI's one-shot commands, as a library: arm, disarm, hold,
land (and wait until parked), reset (the simulator and the fc), go to a point (and follow the
move). Each returns the command's exit code (:mod:`ground.flight`'s) and says what happened
through ``say`` (the CLI: a line on stderr); no answer is NoLink (exit 3)."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

import numpy as np

from ground.checks import CheckError, check_target
from ground.flight import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_REFUSED,
    NODE_LOST_S,
    NoLink,
    Session,
    UsageError,
    command,
)
from ground.link import GroundLink
from ground.texts import eprint
from messages import keys
from messages.dialect import mavlink as mav
from messages.frames import zup_to_ned
from messages.vocabulary import Mode, SimStatus, name_of

Say = Callable[[str], None]
FORCE_DISARM_MAGIC = 21196
GOTO_START_S = 3.0  # for the fc to take the setpoint (it is not acknowledged: re-sent)
GOTO_PROGRESS_S = 5.0


def commanded(link: GroundLink, command_id: int, *params, say: Say = eprint) -> int:
    """COMMAND_LONG with its ack: EXIT_OK, or EXIT_REFUSED saying the result."""
    outcome = command(link, command_id, *params)
    if not outcome.accepted:
        say(f"refused: {outcome.name}")
        return EXIT_REFUSED
    return EXIT_OK


def arm(link: GroundLink, say: Say = eprint) -> int:
    return commanded(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, say=say)


def disarm(link: GroundLink, force: bool, say: Say = eprint) -> int:
    """Disarm; ``force``: also in flight (motors off)."""
    magic = FORCE_DISARM_MAGIC if force else 0
    return commanded(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, magic, say=say)


def hold(link: GroundLink, say: Say = eprint) -> int:
    return commanded(
        link,
        mav.MAV_CMD_DO_SET_MODE,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        Mode.HOLD,
        say=say,
    )


def land(link: GroundLink, timeout_s: float, say: Say = eprint) -> int:
    """LAND: the fc flies the payload back to the sim's initial pose and disarms; the sim parks
    the vehicle there (WAITING). Exit 0 once parked, 1 when refused, NoLink when it does not
    end within ``timeout_s``."""
    if commanded(link, mav.MAV_CMD_NAV_LAND, say=say):
        return EXIT_REFUSED
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = link.latest_state
        hb = link.fc_heartbeat()
        disarmed = hb is not None and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        if st is not None and st.sim_status == SimStatus.WAITING and disarmed:
            say("landed: the simulator parked the vehicle at its initial pose (WAITING)")
            return EXIT_OK
        time.sleep(0.2)
    raise NoLink(f"the landing did not end within {timeout_s:.0f} s")


def reset(s: Session, timeout_s: float, say: Say = eprint) -> int:
    """RESET to the simulator (it parks at once, diverged or not) and to the fc (it disarms
    and forgets mission and failsafes); exit 0 when both accepted."""
    acks: queue.Queue = queue.Queue()
    s.bus.subscribe(["COMMAND_ACK"], lambda m, k: acks.put(m), sender=keys.SIMULATOR)
    cmd = mav.MAV_CMD_TANDEM_RESET
    s.bus.publish(mav.MAVLink_command_long_message(*keys.SIMULATOR, cmd, 0, 0, 0, 0, 0, 0, 0, 0))
    try:
        sim_ack = acks.get(timeout=timeout_s)
    except queue.Empty:
        raise NoLink("tandem-sim did not answer the reset") from None
    if sim_ack.result != mav.MAV_RESULT_ACCEPTED:
        say(f"refused by tandem-sim: {sim_ack.result}")
        return EXIT_REFUSED
    return commanded(s.link, cmd, say=say)


def checked_goto_target(xyz_m, fence) -> np.ndarray:
    """The go-to target (3,) m, z up; UsageError when the reach (``fence``) refuses it."""
    target = np.array(xyz_m, dtype=float)
    try:
        check_target(target, fence)
    except CheckError as exc:
        raise UsageError(f"goto: {exc}") from None
    return target


def goto(
    s: Session,
    target: np.ndarray,
    texts: queue.Queue,
    wait: bool,
    timeout_s: float,
    say: Say = eprint,
) -> int:
    """A blended move of the payload to ``target``, then HOLD; ``texts``: the fc's STATUSTEXT
    as they come. Waits for it (unless not ``wait``): exit 0 on arrival (the fc's ``GOTO
    complete``), 1 when refused or interrupted (another mode before arrival: hold, land, a
    mission, a failsafe) or not reached in ``timeout_s``, NoLink when the fc is lost."""
    hb = s.link.fc_heartbeat()
    if not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        say("refused: the vehicle is disarmed (tandem-gcs arm first)")
        return EXIT_REFUSED
    setpoint = goto_setpoint(target)
    s.bus.publish(setpoint)
    if not wait:
        time.sleep(0.3)
        return EXIT_OK
    return wait_goto(s, target, setpoint, texts, timeout_s, say)


def goto_setpoint(target):
    """SET_POSITION_TARGET_LOCAL_NED to the fc: position only (type mask), NED."""
    return mav.MAVLink_set_position_target_local_ned_message(
        0, *keys.FLIGHT_CONTROLLER, mav.MAV_FRAME_LOCAL_NED, 0b110111111000,
        *zup_to_ned(target), 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def _fc_mode(link: GroundLink) -> int | None:
    hb = link.fc_heartbeat()
    return None if hb is None else hb.custom_mode


def _payload_distance(link: GroundLink, target) -> float:
    st = link.latest_state
    return (
        float("nan") if st is None else float(np.linalg.norm(np.asarray(st.payload_pos) - target))
    )


def wait_goto(
    s: Session, target, setpoint, texts: queue.Queue, timeout_s: float, say: Say = eprint
) -> int:
    """Follow a go-to the fc was just sent (see :func:`goto` for the exit codes)."""
    link = s.link
    started = time.monotonic()
    deadline = started + GOTO_START_S
    taken = False
    last_sent = started
    while not taken:  # the fc says "fc: GOTO [...]" and its heartbeat's mode is GOTO at once
        while not texts.empty():
            text = texts.get_nowait()
            if "GOTO" in text and "refused" in text or text.startswith("fc: GOTO target"):
                say(f"refused: {text.removeprefix('fc: ')}")
                return EXIT_REFUSED
            if text.startswith("fc: GOTO ["):
                taken = True
        if _fc_mode(link) == Mode.GOTO:
            taken = True
        now = time.monotonic()
        if taken:
            break
        if now > deadline:
            say(f"refused: the fc did not start the move within {GOTO_START_S:.0f} s")
            return EXIT_REFUSED
        if now - last_sent >= 0.5:
            s.bus.publish(setpoint)  # not acknowledged: a lost frame is sent again
            last_sent = now
        time.sleep(0.05)
    deadline = time.monotonic() + timeout_s
    last_progress = time.monotonic()
    say(f"moving to {np.round(target, 3).tolist()}: {_payload_distance(link, target):.2f} m to go")
    while True:
        while not texts.empty():
            if texts.get_nowait().startswith("fc: GOTO complete"):
                say(
                    f"reached {np.round(target, 3).tolist()} in {time.monotonic() - started:.1f} s"
                    f" (payload {_payload_distance(link, target):.3f} m from it), holding"
                )
                return EXIT_OK
        if link.silent_s("fc") > NODE_LOST_S:
            raise NoLink(f"tandem-fc lost: no heartbeat for {NODE_LOST_S:.0f} s")
        mode = _fc_mode(link)
        if mode is not None and mode != Mode.GOTO:
            time.sleep(0.3)  # "GOTO complete" may follow the heartbeat that shows HOLD
            if any(t.startswith("fc: GOTO complete") for t in _drain(texts)):
                say(f"reached {np.round(target, 3).tolist()}, holding")
                return EXIT_OK
            say(
                f"interrupted: the fc left GOTO for {name_of(Mode, mode)} before arrival "
                f"(payload {_payload_distance(link, target):.2f} m from the target)"
            )
            return EXIT_INTERRUPTED
        now = time.monotonic()
        if now > deadline:
            say(
                f"not reached within {timeout_s:.0f} s (payload "
                f"{_payload_distance(link, target):.2f} m from the target; the move goes on)"
            )
            return EXIT_INTERRUPTED
        if now - last_progress >= GOTO_PROGRESS_S:
            last_progress = now
            say(f"  {_payload_distance(link, target):.2f} m to go")
        time.sleep(0.1)


def _drain(q: queue.Queue) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out
