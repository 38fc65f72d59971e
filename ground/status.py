"""What ``tandem-gcs status`` and ``watch`` show: which nodes answer (and why not), the fc's
mode, the simulator's state, the controller's status and the drops each node counted."""

from __future__ import annotations

import time

import numpy as np

from ground import preflight as preflight_checks
from ground.flight import Session
from ground.link import NODE_IDS, GroundLink
from ground.stack import STACK_NODES
from ground.texts import NODE_BY_COMPID, mission_running
from messages.dialect import mavlink as mav
from messages.vocabulary import Failsafe, Mode, SimStatus, flag_names, name_of

STATUS_WAIT_S = 1.5  # s: a node that does not answer the request beats within 1 s anyway
STATUS_ASK_S = 0.1  # s between two requests for the heartbeats not heard yet
BUS_NODES = STACK_NODES  # heard by their heartbeat
STATUS_NODES = (*BUS_NODES, "mavlink")  # tandem-mavlink: by its UDP port (no route to its bus
# session: it and the CLI's both listen nowhere)


def failsafe_text(bits: int, mission: bool = True) -> str:
    """Names of the failsafe bits set (``none`` when clear). Without a running ``mission``
    the GCS-loss bit is left out: it is raised between any two CLI commands (each its own
    session), and acts only on a running mission."""
    if not mission:
        bits &= ~int(Failsafe.GCS_LOST)
    names = [name.lower().replace("_", " ") for name in flag_names(Failsafe, bits)]
    return ", ".join(names) or "none"


def gather(s: Session, probes) -> tuple[bool, dict[tuple[str, str, str], int]]:
    """Each running node (by ``probes``; None: every one) asked for its heartbeat (it sends
    its drop counters first) until all are heard, or :data:`STATUS_WAIT_S`: (every request
    answered, drops by (node, key, reason))."""
    drops: dict[tuple[str, str, str], int] = {}

    def on_drops(msg, key):
        who = NODE_BY_COMPID.get(msg.get_srcComponent(), str(msg.get_srcComponent()))
        name = str(msg.key).split("\0", 1)[0]
        drops[(who, name, str(msg.reason).split("\0", 1)[0])] = msg.count

    s.bus.subscribe(["TANDEM_BUS_DROPS"], on_drops)
    running = [n for n in BUS_NODES if probes is None or probes[n].state == "up"]
    deadline = time.monotonic() + STATUS_WAIT_S

    def heard() -> bool:  # the simulator's state comes within ~0.2 s while WAITING, the
        # controller's status every tick while armed
        hb = s.link.fc_heartbeat()
        armed = hb is not None and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        sim = "sim" not in running or s.link.latest_state is not None
        fc = not armed or s.link.latest_status is not None
        return sim and fc and all(s.link.alive(n) for n in running)

    while not (answered := heard()) and time.monotonic() < deadline:
        s.link.request_heartbeats([n for n in running if not s.link.alive(n)])
        time.sleep(STATUS_ASK_S)
    return answered, drops


def drops_text(drops: dict[tuple[str, str, str], int]) -> str:
    """One line per (node, key, reason) counted, or that none were reported."""
    if not drops:
        return "drops: none reported"
    return "\n".join(
        f"drops: {who} {name} {reason}: {n}" for (who, name, reason), n in sorted(drops.items())
    )


def status_text(link: GroundLink, config_dir=None, offset: int = 0, probes=None) -> str:
    """The nodes (up or down, and why), the fc's mode, the simulator's state, the controller's
    status; ``probes``: :func:`stack_probes` (a node's port closed says it is not running)."""
    hb = link.fc_heartbeat()
    armed = bool(hb and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    mode = name_of(Mode, hb.custom_mode) if hb else "?"
    up = {n: link.alive(n) for n in BUS_NODES}
    why = {}
    for n in BUS_NODES:
        if not up[n]:
            seen = link.heard.get(NODE_IDS[n])
            probe = None if probes is None else probes[n]
            if seen is not None:
                why[n] = f"last heartbeat {time.monotonic() - seen[0]:.1f} s ago"
            elif probe is not None and probe.state != "up":
                why[n] = f"not running here: {probe.why}"
            elif probe is not None:
                why[n] = f"its port {probe.endpoint} answers, but no heartbeat (hung, or starting)"
            else:
                why[n] = "no heartbeat heard by this session"
    port = preflight_checks.mavlink_port_bound(config_dir, offset)
    up["mavlink"] = port is not None and port[1]
    if not up["mavlink"]:
        where = f"UDP {port[0]}" if port is not None else "its UDP port"
        why["mavlink"] = f"{where} not bound on this machine (it is seen by its port)"
    lines = ["nodes: " + " ".join(f"{n}={'up' if up[n] else 'down'}" for n in STATUS_NODES)]
    lines += [f"  {n} down: {why[n]}" for n in STATUS_NODES if n in why]
    lines.append(f"fc: mode {mode}, {'armed' if armed else 'disarmed'}")
    st = link.latest_state
    if st is not None:
        p = np.asarray(st.payload_pos)
        lines.append(
            f"sim: {name_of(SimStatus, st.sim_status)}, t = {st.time_usec * 1e-6:.1f} s, "
            f"tick {st.tick}, payload ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m"
        )
    status = link.latest_status
    if status is not None:
        lines.append(
            f"controller: tick {status.tick}, solve {status.solve_time * 1e3:.2f} ms, "
            f"missed deadlines {status.missed_deadlines}, "
            f"failsafes: {failsafe_text(status.failsafe, mission_running(link))}"
        )
    return "\n".join(lines)
