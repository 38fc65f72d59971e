"""tandem-gcs: the ground-station CLI: parses, calls the ground library, prints.

The flight protocol is :mod:`ground.flight`. Exit codes (its constants): 0 done / flight
completed, 1 flight diverged or refused by the vehicle, 2 usage or input error, 3 no
connection (no tandem-fc heard, no answer).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common.config import ConfigError
from common.reach import load_reach
from common.rerun_exe import rerun_binary
from common.timing import load_timing
from ground import first_start, launcher, stack_probe
from ground import preflight as preflight_checks
from ground.campaign import cli as campaign_cli
from ground.checks import CheckError, check_target
from ground.csv_mission import CsvError, load_waypoints_csv
from ground.flight import (
    CONNECT_TIMEOUT_S,
    DEFAULT_BLEND_S,
    EXIT_INTERRUPTED,
    EXIT_NO_LINK,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    LOST_TEXT,
    NODE_LOST_S,
    FlightError,
    FlightOptions,
    NoLink,
    Session,
    UsageError,
    command,
    fly,
)
from ground.link import NODE_IDS, GroundLink
from ground.stack import STACK_NODES, NodeExited, NodeSilent, wait_heard
from ground.summary import clean_summary, summary_table
from ground.trajectories import Figure8, Line, Spiral
from messages import keyadmin, keys, ports
from messages.announce import parse_announcement
from messages.config import ensure_local_keyring, load_bus_config
from messages.dialect import CONTROLLER_IDS
from messages.dialect import mavlink as mav
from messages.frames import zup_to_ned
from messages.keyring import tls_files
from messages.statustext import statustext_messages
from messages.vocabulary import Failsafe, Mode, SimStatus, flag_names, name_of

FORCE_DISARM_MAGIC = 21196
CONTROLLERS = sorted(CONTROLLER_IDS)

EXAMPLES = """examples:
  tandem-gcs demo                         # local stack, paper spiral from the step start
  tandem-gcs up                           # sim, fc, recorder, tandem-mavlink; Ctrl-C stops all
  tandem-gcs status
  tandem-gcs fly spiral --period 20       # blended in from where the payload is
  tandem-gcs fly figure8 --controller lqr --json
  tandem-gcs fly csv waypoints.csv        # columns t,x,y,z (s, m), header required
  tandem-gcs goto 0.5 0 1
"""


def eprint(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


def session(
    args,
    heartbeat: bool = True,
    on_text=None,
    identity=keys.GROUND_STATION,
    listen=None,
    need: tuple[str, ...] | None = ("fc",),
    wait_peers: bool = True,
) -> Session:
    """The ground session of a command's ``--config`` / ``--connect`` (/ ``--drop``), as
    ``identity`` (the ground station's unless a command listens as another node), listening
    on ``listen`` (None: bus.toml's / the environment's). ``on_text=_print_text``: the
    nodes' STATUSTEXT printed as :class:`TextPrinter` does. The nodes in ``need`` are probed
    first (:func:`require_stack`; None: not probed, a stack still starting)."""
    if need is not None:
        require_stack(args, stack_probes(args, identity), need)
    printer = TextPrinter() if on_text is _print_text else None
    connect = tuple(args.connect.split(",")) if args.connect else None
    offset = ports.port_offset(getattr(args, "port_offset", None))
    if connect is None and offset:
        connect = ports.shifted(load_bus_config(args.config, verify_keyring=False), offset).connect
    s = Session(
        args.config,
        connect=connect,
        drop=getattr(args, "drop", 0.0),
        drop_seed=getattr(args, "drop_seed", 0),
        heartbeat=heartbeat,
        on_text=printer or on_text,
        identity=identity,
        listen=listen,
        wait_peers=wait_peers,
    )
    if printer is not None:
        printer.link = s.link
    return s


def stack_probes(args, identity=keys.GROUND_STATION) -> dict[str, stack_probe.Probe] | None:
    """:func:`ground.stack_probe.probe_stack` of the stack this command talks to (None: its
    endpoints are not the nodes' own, e.g. ``--connect``)."""
    cfg = load_bus_config(args.config, verify_keyring=False)
    connect = tuple(args.connect.split(",")) if args.connect else None
    endpoints = stack_probe.node_endpoints(cfg, ports.port_offset(args.port_offset), connect)
    if endpoints is None:
        return None
    ring = Path(cfg.keyring_path)
    tls = cfg.security.enabled and cfg.security.zenoh_tls and tls_files(ring, identity)[1].is_file()
    return stack_probe.probe_stack(endpoints, ring if tls else None, identity)


def require_stack(args, probes, need: tuple[str, ...], waits: bool = False) -> None:
    """NoLink (exit 3) at once, saying what to do, when no node of the stack listens and no
    ``up`` runs, a node presents another key ring's certificate (or refuses this ring's), or
    a node in ``need`` does not listen while no ``up`` runs (one that does may be starting
    it). ``waits``: the command waits for nodes to come (ping): only mismatches are raised."""
    if probes is None:
        return
    offset = ports.port_offset(args.port_offset)
    closed = [p for p in probes.values() if p.state == "closed"]
    if len(closed) == len(probes) and not waits:
        where = ", ".join(f"{p.endpoint} ({LABELS[p.node]})" for p in closed)
        moved = f" --port-offset {offset}" if offset else ""
        hint = "" if offset else " (a stack started with --port-offset N: give it here too)"
        raise NoLink(
            f"no stack here: nothing listens on {where}: start one with "
            f"`tandem-gcs up{moved}`{hint}"
        )
    ring = load_bus_config(args.config, verify_keyring=False).keyring_path
    for p in sorted(probes.values(), key=lambda p: p.node != "fc"):
        if p.state == "tls":
            raise NoLink(
                f"key ring mismatch: {LABELS[p.node]} on {p.endpoint}: {p.why}. {p.fix} "
                f"(this command's key ring: {ring})"
            )
    starting = probes["gcs"].state == "up"  # an `up` runs: its nodes may be starting
    for name in () if waits or starting else need:
        p = probes[name]
        if p.state != "up":
            others = [q.node for q in probes.values() if q.state == "up"]
            raise NoLink(
                f"tandem-{name} is not running here: {p.why} (these answer: "
                f"{', '.join(others) or 'none'}); `tandem-gcs up` starts a whole stack"
            )


LABELS = {
    "sim": "tandem-sim",
    "fc": "tandem-fc",
    "recorder": "the recorder",
    "gcs": "tandem-gcs up",
}


# The fc's notices about the ground station's heartbeat. Each CLI command is a session of its
# own that sends the heartbeat while it lives, so between two commands the link is always
# "lost" and at every command "back": news only when a mission runs (the only mode the
# failsafe acts on). "GCS heartbeat lost: HOLD" (it acted) is always shown.
GCS_LINK_NOTICES = ("fc: GCS link back", "fc: GCS heartbeat lost: continuing")


def mission_running(link: GroundLink | None) -> bool:
    """Whether the fc's latest heartbeat says armed, in MISSION."""
    hb = None if link is None else link.fc_heartbeat()
    return bool(
        hb is not None
        and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        and hb.custom_mode == Mode.MISSION
    )


class TextPrinter:
    """A node's STATUSTEXT on stderr as ``[node] text``. Not shown: flight announcements (the
    ground's protocol text to the recorder, this command's own heard back among them) and the
    fc's GCS-link notices (:data:`GCS_LINK_NOTICES`) unless a mission runs."""

    def __init__(self, link: GroundLink | None = None):
        self.link = link

    def __call__(self, compid, severity, text) -> None:
        if parse_announcement(text) is not None:
            return
        if text in GCS_LINK_NOTICES and not mission_running(self.link):
            return
        eprint(f"[{NODE_BY_COMPID.get(compid, compid)}] {text}")


def _print_text(compid, severity, text) -> None:
    """:class:`TextPrinter` without a link (every GCS-link notice hidden)."""
    TextPrinter()(compid, severity, text)


def _command(link: GroundLink, command_id: int, *params) -> int:
    outcome = command(link, command_id, *params)
    if not outcome.accepted:
        eprint(f"refused: {outcome.name}")
        return EXIT_REFUSED
    return EXIT_OK


# ------------------------------------------------------------------------- commands
STATUS_WAIT_S = 1.5  # s: a node that does not answer the request beats within 1 s anyway
STATUS_ASK_S = 0.1  # s between two requests for the heartbeats not heard yet


def failsafe_text(bits: int, mission: bool = True) -> str:
    """Names of the failsafe bits set (``none`` when clear). Without a running ``mission``
    the GCS-loss bit is left out: it is raised between any two CLI commands (each its own
    session), and acts only on a running mission."""
    if not mission:
        bits &= ~int(Failsafe.GCS_LOST)
    names = [name.lower().replace("_", " ") for name in flag_names(Failsafe, bits)]
    return ", ".join(names) or "none"


def cmd_status(args) -> int:
    """One shot: the nodes' probes (:func:`stack_probes`), then each running node asked for
    its heartbeat (it sends its drop counters first) and heard, or :data:`STATUS_WAIT_S`; exit
    3 when the fc is down."""
    drops: dict = {}

    def on_drops(msg, key):
        who = NODE_BY_COMPID.get(msg.get_srcComponent(), str(msg.get_srcComponent()))
        name = str(msg.key).split("\0", 1)[0]
        drops[(who, name, str(msg.reason).split("\0", 1)[0])] = msg.count

    probes = stack_probes(args)
    require_stack(args, probes, ())
    # opened at once (it waits for the heartbeats it asks for); closed without the linger
    # when every request was answered: ~0.6 s in all (was 1.1 s with both)
    s = session(args, heartbeat=False, need=None, wait_peers=False)
    answered = False
    try:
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
        print(_status_text(s.link, args.config, ports.port_offset(args.port_offset), probes))
        if drops:
            for (who, name, reason), n in sorted(drops.items()):
                print(f"drops: {who} {name} {reason}: {n}")
        else:
            print("drops: none reported")
        return EXIT_OK if s.link.alive("fc") else EXIT_NO_LINK
    finally:
        s.close(linger=not answered)


BUS_NODES = STACK_NODES  # heard by their heartbeat
STATUS_NODES = (*BUS_NODES, "mavlink")  # tandem-mavlink: by its UDP port (no route to its bus
# session: it and the CLI's both listen nowhere)
NODE_BY_COMPID = {
    keys.MAVLINK_BRIDGE.compid: "mavlink",
    keys.FLIGHT_CONTROLLER.compid: "fc",
    keys.SIMULATOR.compid: "sim",
    keys.RECORDER.compid: "recorder",
    keys.GROUND_STATION.compid: "gcs",
}


def _status_text(link: GroundLink, config_dir=None, offset: int = 0, probes=None) -> str:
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


def cmd_watch(args) -> int:
    with session(args, heartbeat=False, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        try:
            while True:
                print(
                    "\033[2J\033[H"
                    + _status_text(s.link, args.config, ports.port_offset(args.port_offset)),
                    flush=True,
                )
                time.sleep(args.interval)
        except KeyboardInterrupt:
            return EXIT_OK


def cmd_ping(args) -> int:
    # a probe listens nowhere: inside a node's container it must not take the node's port
    identity = keyadmin.NAMES[args.as_identity]
    require_stack(args, stack_probes(args, identity), (), waits=True)
    with session(args, heartbeat=False, identity=identity, listen=(), need=None) as s:
        return EXIT_OK if s.link.wait_for(args.node, args.timeout) else EXIT_NO_LINK


def cmd_arm(args) -> int:
    with session(args, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        return _command(s.link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def cmd_disarm(args) -> int:
    with session(args, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        force = FORCE_DISARM_MAGIC if args.force else 0
        return _command(s.link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, force)


def cmd_hold(args) -> int:
    with session(args, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        return _command(
            s.link,
            mav.MAV_CMD_DO_SET_MODE,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            Mode.HOLD,
        )


def cmd_land(args) -> int:
    """LAND: the fc flies the payload back to the sim's initial pose and disarms; the sim parks
    the vehicle there (WAITING). Exit 0 once parked, 1 when refused, 3 when it does not end."""
    with session(args, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        if _command(s.link, mav.MAV_CMD_NAV_LAND):
            return EXIT_REFUSED
        deadline = time.monotonic() + args.land_timeout
        while time.monotonic() < deadline:
            st = s.link.latest_state
            hb = s.link.fc_heartbeat()
            disarmed = hb is not None and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
            if st is not None and st.sim_status == SimStatus.WAITING and disarmed:
                eprint("landed: the simulator parked the vehicle at its initial pose (WAITING)")
                return EXIT_OK
            time.sleep(0.2)
        raise NoLink(f"the landing did not end within {args.land_timeout:.0f} s")


def cmd_reset(args) -> int:
    """RESET to the simulator (it parks at once, diverged or not) and to the fc (it disarms
    and forgets mission and failsafes); exit 0 when both accepted."""
    with session(args, on_text=_print_text) as s:
        s.require_fc(args.timeout)
        acks: queue.Queue = queue.Queue()
        s.bus.subscribe(["COMMAND_ACK"], lambda m, k: acks.put(m), sender=keys.SIMULATOR)
        reset = mav.MAV_CMD_TANDEM_RESET
        s.bus.publish(
            mav.MAVLink_command_long_message(*keys.SIMULATOR, reset, 0, 0, 0, 0, 0, 0, 0, 0)
        )
        try:
            sim_ack = acks.get(timeout=args.timeout)
        except queue.Empty:
            raise NoLink("tandem-sim did not answer the reset") from None
        if sim_ack.result != mav.MAV_RESULT_ACCEPTED:
            eprint(f"refused by tandem-sim: {sim_ack.result}")
            return EXIT_REFUSED
        return _command(s.link, reset)


GOTO_START_S = 3.0  # for the fc to take the setpoint (it is not acknowledged: re-sent)
GOTO_PROGRESS_S = 5.0


def cmd_goto(args) -> int:
    """A blended move of the payload to X Y Z, then HOLD. Waits for it (unless ``--no-wait``):
    exit 0 on arrival (the fc's ``GOTO complete``), 1 when refused or interrupted (another
    mode before arrival: hold, land, a mission, a failsafe) or not reached in
    ``--goto-timeout``, 3 when the fc is lost."""
    target = np.array([args.x, args.y, args.z], dtype=float)
    try:
        check_target(target, load_reach(args.config)[1])
    except CheckError as exc:
        raise UsageError(f"goto: {exc}") from None
    texts: queue.Queue = queue.Queue()

    def on_text(compid, severity, text):
        printer(compid, severity, text)
        if compid == keys.FLIGHT_CONTROLLER.compid:
            texts.put(text)

    printer = TextPrinter()
    with session(args, on_text=on_text) as s:
        printer.link = s.link
        s.require_fc(args.timeout)
        hb = s.link.fc_heartbeat()
        if not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
            eprint("refused: the vehicle is disarmed (tandem-gcs arm first)")
            return EXIT_REFUSED
        setpoint = _goto_setpoint(target)
        s.bus.publish(setpoint)
        if args.no_wait:
            time.sleep(0.3)
            return EXIT_OK
        return _wait_goto(s, target, setpoint, texts, args.goto_timeout)


def _goto_setpoint(target):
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


def _wait_goto(s: Session, target, setpoint, texts: queue.Queue, timeout_s: float) -> int:
    """Follow a go-to the fc was just sent (see :func:`cmd_goto` for the exit codes)."""
    link = s.link
    started = time.monotonic()
    deadline = started + GOTO_START_S
    taken = False
    last_sent = started
    while not taken:  # the fc says "fc: GOTO [...]" and its heartbeat's mode is GOTO at once
        while not texts.empty():
            text = texts.get_nowait()
            if "GOTO" in text and "refused" in text or text.startswith("fc: GOTO target"):
                eprint(f"refused: {text.removeprefix('fc: ')}")
                return EXIT_REFUSED
            if text.startswith("fc: GOTO ["):
                taken = True
        if _fc_mode(link) == Mode.GOTO:
            taken = True
        now = time.monotonic()
        if taken:
            break
        if now > deadline:
            eprint(f"refused: the fc did not start the move within {GOTO_START_S:.0f} s")
            return EXIT_REFUSED
        if now - last_sent >= 0.5:
            s.bus.publish(setpoint)  # not acknowledged: a lost frame is sent again
            last_sent = now
        time.sleep(0.05)
    deadline = time.monotonic() + timeout_s
    last_progress = time.monotonic()
    eprint(
        f"moving to {np.round(target, 3).tolist()}: {_payload_distance(link, target):.2f} m to go"
    )
    while True:
        while not texts.empty():
            if texts.get_nowait().startswith("fc: GOTO complete"):
                eprint(
                    f"reached {np.round(target, 3).tolist()} in {time.monotonic() - started:.1f} s"
                    f" (payload {_payload_distance(link, target):.3f} m from it), holding"
                )
                return EXIT_OK
        if not link.alive("fc", NODE_LOST_S):
            raise NoLink(f"tandem-fc lost: no heartbeat for {NODE_LOST_S:.0f} s")
        mode = _fc_mode(link)
        if mode is not None and mode != Mode.GOTO:
            time.sleep(0.3)  # "GOTO complete" may follow the heartbeat that shows HOLD
            if any(t.startswith("fc: GOTO complete") for t in _drain(texts)):
                eprint(f"reached {np.round(target, 3).tolist()}, holding")
                return EXIT_OK
            eprint(
                f"interrupted: the fc left GOTO for {name_of(Mode, mode)} before arrival "
                f"(payload {_payload_distance(link, target):.2f} m from the target)"
            )
            return EXIT_INTERRUPTED
        now = time.monotonic()
        if now > deadline:
            eprint(
                f"not reached within {timeout_s:.0f} s (payload "
                f"{_payload_distance(link, target):.2f} m from the target; the move goes on)"
            )
            return EXIT_INTERRUPTED
        if now - last_progress >= GOTO_PROGRESS_S:
            last_progress = now
            eprint(f"  {_payload_distance(link, target):.2f} m to go")
        time.sleep(0.1)


def _drain(q: queue.Queue) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


# ----------------------------------------------------------------------------- fly
def build_trajectory(args):
    """The trajectory named by ``fly``'s subcommand, before blending."""
    kind = args.trajectory
    if not args.no_blend and kind != "line" and args.blend is not None:
        _positive(args, "blend")
    try:
        if kind == "spiral":
            _positive(args, "radius", "period", "duration")
            if not np.isfinite(args.climb):
                raise UsageError(f"--climb must be a finite number, got {args.climb}")
            return Spiral(args.radius, args.period, args.climb, args.duration)
        if kind == "figure8":
            _positive(args, "size", "period", "duration")
            return Figure8(args.size, args.period, args.duration)
        if kind == "line":
            _positive(args, "speed")
            return Line((0.0, 0.0, 0.0), (args.x, args.y, args.z), args.speed)
        if kind == "csv":
            return load_waypoints_csv(args.file)
    except CsvError as exc:
        raise UsageError(str(exc)) from None
    raise UsageError(f"unknown trajectory {kind}")


def _positive(args, *names) -> None:
    for name in names:
        value = getattr(args, name)
        if not (np.isfinite(value) and value > 0):
            raise UsageError(f"--{name} must be a positive number, got {value}")


def flight_options(args) -> FlightOptions:
    """The :class:`FlightOptions` of ``fly`` / ``demo`` arguments."""
    line = args.trajectory == "line"
    return FlightOptions(
        trajectory=args.trajectory,
        blend_s=None if args.no_blend else DEFAULT_BLEND_S if args.blend is None else args.blend,
        blend_fits=args.blend is None,
        controller=args.controller,
        line_to=(args.x, args.y, args.z) if line else None,
        line_speed_m_s=args.speed if line else 0.2,
        timeout_s=args.timeout,
        wall_timeout_s=args.wall_timeout,
        preset=getattr(args, "preset", None),
    )


def print_summary(summary: dict, as_json: bool) -> None:
    clean = clean_summary(summary)
    print(json.dumps(clean, allow_nan=False) if as_json else summary_table(clean))


def cmd_fly(args) -> int:
    traj = build_trajectory(args)  # input errors exit 2 before anything is sent
    with session(args, on_text=_print_text) as s:
        summary, code = fly(s, traj, flight_options(args), on_progress=eprint)
    print_summary(summary, args.json)
    return code


# ------------------------------------------------------------------------ up / demo
VIEWER_WEB_PORT, VIEWER_GRPC_PORT = 9090, 9876  # up --viewer: rerun --serve-web


def preflight(args) -> None:
    """Before anything starts (nothing is created or spawned when this raises): every config
    file checked with its process's schema (ConfigError, exit 2) and the stack's ports free
    (NoLink, exit 3: another stack holds them); ports of the optional nodes only warned of."""
    preset = getattr(args, "preset", None)
    preflight_checks.check_config(args.config, preset)
    offset = ports.port_offset(getattr(args, "port_offset", None))
    viewer = args.viewer_port + offset if getattr(args, "viewer", False) else None
    mavlink = not getattr(args, "no_mavlink", False)
    required, optional = preflight_checks.taken_ports(args.config, mavlink, viewer, offset)
    if required:
        raise NoLink(
            f"port {', '.join(required)} in use: another stack? (stop it, or move this one's "
            "ports: --port-offset N)"
        )
    for taken in optional:
        eprint(f"warning: port {taken} in use: that node may not start")


def start_stack(args, stack: launcher.Stack) -> tuple[float, bool]:
    """sim and fc (required), the recorder (restarted: its failure never stops a flight),
    tandem-mavlink (optional: its UDP ports may be taken) and, with ``--viewer``, Rerun's web
    viewer the recorder streams to. Checks the config and the ports first (:func:`preflight`),
    then creates the bus key ring when security needs one. Returns (start timeout s, first
    start): ``--start-timeout``, longer while the nodes' kernels are not compiled yet."""
    preflight(args)
    preset = getattr(args, "preset", None)
    sensors = load_timing(args.config, preset).sensors == "simulated"
    started = first_start.start_timeout(args.start_timeout, sensors, eprint)
    ring, created = ensure_local_keyring(args.config)
    if created:
        eprint(f"tandem-gcs: created key ring {ring} (keys for {len(created)} identities)")
    mode = "realtime" if getattr(args, "realtime", False) else None
    common = launcher.node_args(args.config, mode, getattr(args, "speed", None))
    config = ["--config", args.config] if args.config else []
    preset = ["--preset", args.preset] if getattr(args, "preset", None) else []
    offset = ports.port_offset(getattr(args, "port_offset", None))
    if offset:
        eprint(f"ports moved by {offset} (--port-offset): other commands need it too")
    env = {role: ports.node_env(args.config, role, offset) for role in ("simulator", "flight")}
    stack.start("sim", "tandem-sim", [*common, *preset], env=env["simulator"])
    fc_args = ["run", *common, *preset]
    fc_args += ["--controller", args.controller] if args.controller else []
    stack.start("fc", "tandem-fc", fc_args, env=env["flight"])
    record = list(config)
    if getattr(args, "viewer", False):
        web = args.viewer_port + offset
        viewer = ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port"]
        viewer += [str(web), "--port", str(web + 1)]
        stack.start("viewer", rerun_binary(), viewer, policy=launcher.OPTIONAL, stop_last=True)
        grpc = f"rerun+http://127.0.0.1:{web + 1}/proxy"
        record += ["--connect", grpc]
        eprint(f"viewer: http://127.0.0.1:{web}/?url={grpc} (Rerun's web viewer, live)")
    stack.start(
        "recorder",
        "tandem-recorder",
        record,
        policy=launcher.RESTART,
        env=ports.node_env(args.config, "recorder", offset),
    )
    if not getattr(args, "no_mavlink", False):
        bridge = list(common)
        udp = preflight_checks.mavlink_ports(args.config, offset) if offset else None
        if udp is not None:
            bridge += ["--gcs-port", str(udp[1]), "--api-port", str(udp[2])]
        mav_env = ports.node_env(args.config, None, offset)
        stack.start("mavlink", "tandem-mavlink", bridge, policy=launcher.OPTIONAL, env=mav_env)
    return started


def wait_stack(alive, stack: launcher.Stack, started: tuple[float, bool], stop=None) -> None:
    """Wait until every node of ``stack`` runs and its heartbeat is heard (``alive(node)``,
    :func:`ground.stack.wait_heard`), ``started``: :func:`start_stack`'s (timeout s, first
    start); ``stop`` (an Event) aborts the wait.

    A heartbeat counts only while the stack's own process of that node is alive: the ports
    were free before it started (:func:`preflight`), so what answers there is that process,
    not another stack. A node that exits first ends the wait with its own error: a config
    error (its exit code 2) is a usage error, anything else a node lost (exit 3)."""
    timeout_s, first = started
    doing = " (compiling its numba kernels: a first start)" if first else ""

    def waiting(node: str, left_s: float) -> None:
        eprint_progress(f"waiting for tandem-{node}{doing} ...", left_s)

    try:
        wait_heard(stack, alive, timeout_s, stop=stop, on_wait=waiting, poll_s=0.05)
    except NodeExited as exc:
        raise UsageError(str(exc)) if exc.code == EXIT_USAGE else NoLink(str(exc)) from None
    except NodeSilent as exc:
        raise NoLink(f"tandem-{exc.name} not heard within {timeout_s:.0f} s{doing}") from None


class StackWatch:
    """``up``'s own light bus session (context manager): the nodes' heartbeats only, and
    the ground's STATUSTEXT saying which node it lost (``fly`` in another terminal names it).
    It listens on bus.toml's ground endpoint when that is free, so that the CLI's sessions
    (which listen nowhere, and connect to every node's endpoint) hear it."""

    def __init__(self, config_dir, offset: int = 0):
        from messages.bus import Bus
        from messages.codec import Codec

        cfg = ports.shifted(load_bus_config(config_dir, node="ground"), offset)
        if not all(preflight_checks.endpoint_free(e) for e in cfg.listen):
            cfg = cfg.with_endpoints(listen=())
        self.bus = Bus(cfg, Codec(*keys.GROUND_STATION))
        self.heard: dict[tuple[int, int], float] = {}
        self.bus.subscribe(["HEARTBEAT"], self._on_heartbeat)

    def _on_heartbeat(self, msg, key) -> None:
        self.heard[(msg.get_srcSystem(), msg.get_srcComponent())] = time.monotonic()

    def alive(self, node: str, within_s: float = 3.0) -> bool:
        seen = self.heard.get(NODE_IDS[node])
        return seen is not None and time.monotonic() - seen <= within_s

    def say(self, severity: int, text: str) -> None:
        for msg in statustext_messages(severity, text, 1):
            self.bus.publish(msg)

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> StackWatch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_last_progress = [0.0]


def eprint_progress(text: str, left_s: float) -> None:
    """A progress line at most every 5 s (long start-ups: numba compiling on a first run)."""
    now = time.monotonic()
    if now - _last_progress[0] >= 5.0:
        if _last_progress[0]:
            eprint(f"{text} ({left_s:.0f} s left)")
        _last_progress[0] = now


def cmd_up(args) -> int:
    """Start the stack, say "stack up" once each of its nodes answers, supervise it until
    Ctrl-C / SIGTERM (exit 0) or a required node dies (exit 3, the node and its error named,
    also on the bus for a ``fly`` running against this stack)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    code = EXIT_OK
    with launcher.Stack(Path(args.log_dir) if args.log_dir else None) as stack:
        started = start_stack(args, stack)
        with StackWatch(args.config, ports.port_offset(args.port_offset)) as watch:
            wait_stack(watch.alive, stack, started, stop)
            if not stop.is_set():
                eprint(
                    "stack up: " + ", ".join(f"{n} (pid {p.pid})" for n, p in stack.procs.items())
                )
            while not stop.is_set():
                for line in stack.supervise():
                    eprint(line)
                if stack.dead():
                    name, died = next(iter(stack.dead().items()))
                    how = f"exited {died}"
                    if died < 0:
                        how += f" ({signal.Signals(-died).name})"
                    text = f"{LOST_TEXT}tandem-{name} {how}; stopping the stack"
                    watch.say(mav.MAV_SEVERITY_CRITICAL, text)
                    eprint(f"{text}; its last words:\n{stack.log_error(name)}")
                    code = EXIT_NO_LINK
                    break
                stop.wait(0.2)
        codes = stack.stop()
    eprint("stack down: " + ", ".join(f"{n} exit {c}" for n, c in codes.items()))
    return code


def cmd_demo(args) -> int:
    args.trajectory = "spiral"
    args.radius, args.period, args.climb, args.duration = 1.0, 20.0, 0.1, 30.0
    args.no_blend = True
    with launcher.Stack(Path(args.log_dir) if args.log_dir else None) as stack:
        started = start_stack(args, stack)
        with session(args, on_text=_print_text, need=None) as s:
            wait_stack(s.link.alive, stack, started)
            summary, code = fly(s, build_trajectory(args), flight_options(args), on_progress=eprint)
            s.close(linger=False)  # what it sent was answered: no close_linger before the stop
        codes = stack.stop()
    if any(c not in (0, -signal.SIGTERM) for c in codes.values()):
        eprint(f"warning: node exit codes {codes}")
    print_summary(summary, args.json)
    return code


# ---------------------------------------------------------------------------- parser
def package_version() -> str:
    """The installed tandem package's version (pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tandem")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tandem-gcs",
        description="Ground station for the tandem SIL stack (MAVLink over Zenoh).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXAMPLES,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", help="config directory (default: the project's config/)")
    common.add_argument("--connect", help="Zenoh endpoints to connect to, comma-separated")
    common.add_argument(
        "--port-offset",
        type=int,
        default=None,
        metavar="N",
        help=f"the stack's ports moved by N (up: start it so; default ${ports.PORT_OFFSET_ENV} "
        "or 0): stacks side by side",
    )
    common.add_argument(
        "--timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        help=f"seconds to wait for the vehicle (default {CONNECT_TIMEOUT_S:.0f})",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, func, help_, examples=""):
        sp = sub.add_parser(
            name,
            parents=[common],
            help=help_,
            description=help_,
            epilog=("examples:\n" + examples) if examples else None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(func=func)
        return sp

    add(
        "status",
        cmd_status,
        "one-shot status: nodes alive, mode, armed, payload, last tick",
        "  tandem-gcs status\n",
    )
    w = add("watch", cmd_watch, "live status, refreshing", "  tandem-gcs watch --interval 1\n")
    w.add_argument("--interval", type=float, default=0.5, help="refresh period, s")
    pg = add(
        "ping",
        cmd_ping,
        "exit 0 when the node's heartbeat is heard (healthchecks)",
        "  tandem-gcs ping --node fc\n",
    )
    pg.add_argument("--node", choices=["sim", "fc", "recorder"], required=True)
    pg.add_argument(
        "--as",
        dest="as_identity",
        choices=sorted(keyadmin.NAMES),
        default="gcs",
        help="listen as this identity (its key and TLS certificate): a compose healthcheck "
        "pings as the container's own node, whose certificate is the only one it holds",
    )
    add(
        "arm",
        cmd_arm,
        "arm the vehicle (HOLD at the current payload position)",
        "  tandem-gcs arm\n",
    )
    d = add(
        "disarm",
        cmd_disarm,
        "disarm (refused in flight unless --force)",
        "  tandem-gcs disarm --force\n",
    )
    d.add_argument("--force", action="store_true", help="disarm even in flight (motors off)")
    add("hold", cmd_hold, "hold the payload where it is", "  tandem-gcs hold\n")
    ld = add(
        "land",
        cmd_land,
        "fly the payload back to the start pose and disarm; the simulator parks it (WAITING)",
        "  tandem-gcs land\n",
    )
    ld.add_argument(
        "--land-timeout", type=float, default=120.0, help="give up after this many s (default 120)"
    )
    add(
        "reset",
        cmd_reset,
        "park the vehicle at the start pose at once (also after a divergence), disarmed",
        "  tandem-gcs reset\n",
    )
    g = add(
        "goto",
        cmd_goto,
        "blended move of the payload to X Y Z (m, z up), then HOLD; waits for arrival (exit 0; "
        "1 refused, interrupted or not reached)",
        "  tandem-gcs goto 0.5 0 1\n  tandem-gcs goto 0 0 1 --no-wait\n",
    )
    for axis in "xyz":
        g.add_argument(axis, type=float, metavar=axis.upper())
    g.add_argument("--no-wait", action="store_true", help="send the target and exit at once")
    g.add_argument(
        "--goto-timeout",
        type=float,
        default=120.0,
        help="exit 1 when not reached after this many s (default 120; the move goes on)",
    )

    fly_common = argparse.ArgumentParser(add_help=False)
    fly_common.add_argument(
        "--no-blend",
        action="store_true",
        help="start the reference where it starts (the paper's step start)",
    )
    fly_common.add_argument(
        "--blend",
        type=float,
        default=None,
        help=f"blend-in time, s (default {DEFAULT_BLEND_S:g}, lengthened up to 4x when the "
        "vehicle could not fly it from where the payload is)",
    )
    fly_common.add_argument("--controller", choices=CONTROLLERS, help="switch control law first")
    fly_common.add_argument(
        "--json", action="store_true", help="print the summary as one JSON line on stdout"
    )
    fly_common.add_argument(
        "--wall-timeout", type=float, default=None, help="give up after this many wall seconds"
    )
    fly_common.add_argument(
        "--preset",
        default=None,
        help="the preset the stack flies (tandem-fc --preset): judged on limits.toml's"
        " [presets.NAME] (paper, held: also on the paper's bands)",
    )
    fly_common.add_argument("--drop", type=float, default=0.0, help=argparse.SUPPRESS)
    fly_common.add_argument("--drop-seed", type=int, default=0, help=argparse.SUPPRESS)
    f = add(
        "fly",
        cmd_fly,
        "upload a trajectory, fly it, print a summary",
        "  tandem-gcs fly spiral --radius 1 --period 20\n  tandem-gcs fly csv path.csv --json\n",
    )
    fsub = f.add_subparsers(dest="trajectory", required=True, metavar="TRAJECTORY")

    def add_traj(name, help_, examples):
        sp = fsub.add_parser(
            name,
            parents=[common, fly_common],
            help=help_,
            description=help_,
            epilog="examples:\n" + examples,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.set_defaults(func=cmd_fly)
        return sp

    sp = add_traj(
        "spiral",
        "x = r cos(2 pi t/T), y = r sin(2 pi t/T), z = c t",
        "  tandem-gcs fly spiral --no-blend\n",
    )
    sp.add_argument("--radius", type=float, default=1.0, help="m (default 1)")
    sp.add_argument("--period", type=float, default=20.0, help="s (default 20)")
    sp.add_argument("--climb", type=float, default=0.1, help="m/s (default 0.1)")
    sp.add_argument("--duration", type=float, default=30.0, help="s (default 30)")
    f8 = add_traj(
        "figure8",
        "x = a sin(2 pi t/T), y = (a/2) sin(4 pi t/T)",
        "  tandem-gcs fly figure8 --period 20\n",
    )
    f8.add_argument("--size", type=float, default=1.0, help="a, m (default 1)")
    f8.add_argument("--period", type=float, default=20.0, help="s (default 20)")
    f8.add_argument("--duration", type=float, default=30.0, help="s (default 30)")
    ln = add_traj(
        "line", "straight line from the payload to X Y Z", "  tandem-gcs fly line 1 0 0.5\n"
    )
    for axis in "xyz":
        ln.add_argument(axis, type=float, metavar=axis.upper())
    ln.add_argument("--speed", type=float, default=0.2, help="m/s (default 0.2)")
    cs = add_traj(
        "csv",
        "timed waypoints from a CSV (header t,x,y,z; s and m)",
        "  tandem-gcs fly csv mission.csv\n",
    )
    cs.add_argument("file", help="CSV path")

    stack_common = argparse.ArgumentParser(add_help=False)
    stack_common.add_argument("--controller", choices=CONTROLLERS, help="control law")
    stack_common.add_argument(
        "--preset",
        default=None,
        help="controller.toml and timing.toml preset for sim and fc: paper (the paper's MPC, "
        "5 Hz rotor speeds held), held (the default MPC without the inner loop)",
    )
    stack_common.add_argument(
        "--speed", type=float, default=None, help="lockstep speed factor (0 = as fast as possible)"
    )
    stack_common.add_argument("--log-dir", default=None, help="write each node's log here")
    stack_common.add_argument(
        "--no-mavlink",
        action="store_true",
        help="do not start tandem-mavlink (the MAVLink/UDP bridge for QGroundControl, MAVProxy, MAVSDK)",
    )
    stack_common.add_argument(
        "--start-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for every node's heartbeat (default 30; a first start, its numba "
        f"kernels not compiled yet, waits {first_start.COMPILE_ALLOWANCE_S:.0f} s more and says so)",
    )
    u = sub.add_parser(
        "up",
        parents=[common, stack_common],
        help="start tandem-sim, tandem-fc, the recorder and tandem-mavlink; Ctrl-C stops them all",
        description="start tandem-sim, tandem-fc, the recorder and tandem-mavlink (unless\n"
        "--no-mavlink); 'stack up' once each of them answers; exit 3 when one is lost, 2 on a\n"
        "config error (every config file is checked before anything starts); Ctrl-C stops\n"
        "them all",
        epilog="examples:\n  tandem-gcs up\n  tandem-gcs up --realtime\n"
        "  tandem-gcs up --port-offset 100   # a second stack beside the first\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    u.add_argument("--realtime", action="store_true", help="wall-clock mode instead of lockstep")
    u.add_argument(
        "--viewer",
        action="store_true",
        help="also serve Rerun's web viewer, streaming the bus live (prints its URL)",
    )
    u.add_argument(
        "--viewer-port",
        type=int,
        default=VIEWER_WEB_PORT,
        help=f"web viewer port (default {VIEWER_WEB_PORT}; its gRPC port is the next one)",
    )
    u.set_defaults(func=cmd_up)
    dm = sub.add_parser(
        "demo",
        parents=[common, stack_common],
        help="up + fly the paper's spiral from the step start + summary + down",
        description="up + fly the paper's spiral from the step start + summary",
        epilog="examples:\n  tandem-gcs demo\n  tandem-gcs demo --json\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dm.add_argument("--json", action="store_true", help="summary as one JSON line on stdout")
    dm.add_argument("--wall-timeout", type=float, default=None, help=argparse.SUPPRESS)
    dm.set_defaults(func=cmd_demo, realtime=False, blend=None, drop=0.0, drop_seed=0)
    add_telemetry_commands(sub)
    return p


# ------------------------------------------------------- record / report / compare
def add_telemetry_commands(sub) -> None:
    """``record`` (tandem-recorder's), ``report``, ``compare`` (rerun and matplotlib load only when
    they run)."""

    def add(name, func, help_, examples):
        sp = sub.add_parser(
            name,
            help=help_,
            description=help_,
            epilog="examples:\n" + examples,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.add_argument("--config", help="config directory (default: the project's config/)")
        sp.set_defaults(func=func)
        return sp

    sub.add_parser(
        "record",
        add_help=False,  # main() hands every argument to tandem-recorder (its --help too)
        help="record every tandem message to a Rerun file per flight (tandem-recorder; "
        "SIGINT/SIGTERM: flush, close)",
    )
    rp = add(
        "report",
        _telemetry("report", "run_report"),
        "flight summary and the paper's figures from a recording",
        "  tandem-gcs report recordings/FILE.rrd --out figures/ --json\n",
    )
    rp.add_argument("file", help="a .rrd written by tandem-gcs record")
    rp.add_argument("--out", help="directory for the PNG figures (default: next to FILE)")
    rp.add_argument("--json", action="store_true", help="summary as one JSON line on stdout")
    rp.add_argument(
        "--preset", default=None, help="the preset the flight flew: judged on its limits.toml table"
    )
    c = add(
        "compare",
        _telemetry("compare", "run_compare"),
        "fly MPC and LQR on the spiral (step start) and figure-eight (blend-in); table + figures",
        "  tandem-gcs compare --out docs/paper\n",
    )
    c.add_argument("--out", default="comparison", help="output directory (default comparison/)")
    c.add_argument("--spiral-duration", type=float, default=30.0, help="s (default 30)")
    c.add_argument("--figure8-duration", type=float, default=30.0, help="s (default 30)")
    campaign_cli.add_subcommand(sub, _telemetry("campaign.runner", "run_campaign"))
    k = sub.add_parser(
        "keys",
        help="list, create or rotate the bus key ring",
        description="The bus key ring: list, create (also done by up/demo), rotate.",
        epilog="examples:\n  tandem-gcs keys list\n  tandem-gcs keys rotate gcs\n",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    keyadmin.add_arguments(k)
    k.set_defaults(func=keyadmin.run)


def _telemetry(module: str, name: str):
    def run(args) -> int:
        import importlib

        return getattr(importlib.import_module(f"ground.{module}"), name)(args)

    return run


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["record"]:  # the recorder is its own process package: run it in this pid
        os.execv(sys.executable, [sys.executable, "-m", "recorder", *argv[1:]])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        eprint(f"tandem-gcs: error: {exc}")
        return exc.exit_code
    except ConfigError as exc:
        eprint(f"tandem-gcs: config error: {exc}")
        return EXIT_USAGE
    except FlightError as exc:
        eprint(f"tandem-gcs: {exc}")
        return exc.exit_code
    except ports.PortOffsetError as exc:
        eprint(f"tandem-gcs: error: {exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return _stdout_gone()


def _stdout_gone() -> int:
    """stdout's reader left (``tandem-gcs report --json | head``): no traceback, and none at
    exit when Python flushes stdout (it is pointed at /dev/null); exit 141 as for SIGPIPE."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 128 + signal.SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
