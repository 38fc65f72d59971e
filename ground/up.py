"""The stack ``tandem-gcs up`` and ``demo`` run: the config and ports checked before anything
starts, the nodes started by their console scripts (:mod:`ground.launcher`), the wait for
every heartbeat (:func:`ground.stack.wait_heard`), and ``up``'s supervision until Ctrl-C or a
node's death, said on the bus (:data:`ground.flight.LOST_TEXT`) for a ``fly`` against it."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from common.rerun_exe import rerun_binary
from common.timing import load_timing
from ground import first_start, launcher
from ground import preflight as preflight_checks
from ground.connect import LABELS
from ground.flight import EXIT_NO_LINK, EXIT_OK, EXIT_USAGE, LOST_TEXT, NoLink, UsageError
from ground.link import NODE_IDS
from ground.stack import NodeExited, NodeSilent, wait_heard
from ground.texts import eprint
from ground.tls_refusals import RefusalNotices
from messages import keys, ports
from messages.config import ensure_local_keyring, load_bus_config
from messages.dialect import CONTROLLER_IDS
from messages.dialect import mavlink as mav
from messages.statustext import statustext_messages

Say = Callable[[str], None]
VIEWER_WEB_PORT, VIEWER_GRPC_PORT = 9090, 9876  # up --viewer: rerun --serve-web


@dataclass(frozen=True)
class StackOptions:
    """How ``up`` / ``demo`` start the stack: ``config`` directory, the ``preset`` sim and fc
    fly, the fc's ``controller``, ``realtime`` (else lockstep) at ``speed`` (lockstep factor),
    ``port_offset`` (None: ``$TANDEM_PORT_OFFSET``), ``mavlink`` (start tandem-mavlink),
    ``viewer`` on ``viewer_port`` (Rerun's web viewer), ``start_timeout_s`` for every
    heartbeat, ``log_dir`` for each node's log (None: none kept)."""

    config: str | None = None
    preset: str | None = None
    controller: str | None = None
    realtime: bool = False
    speed: float | None = None
    port_offset: int | None = None
    mavlink: bool = True
    viewer: bool = False
    viewer_port: int = VIEWER_WEB_PORT
    start_timeout_s: float = 30.0
    log_dir: str | None = None

    @classmethod
    def from_args(cls, args) -> StackOptions:
        """The options of ``up`` / ``demo`` arguments (:func:`add_arguments`)."""
        return cls(
            config=args.config,
            preset=args.preset,
            controller=args.controller,
            realtime=args.realtime,
            speed=args.speed,
            port_offset=args.port_offset,
            mavlink=args.mavlink,
            viewer=getattr(args, "viewer", False),
            viewer_port=getattr(args, "viewer_port", VIEWER_WEB_PORT),
            start_timeout_s=args.start_timeout,
            log_dir=args.log_dir,
        )


MAVLINK_HELP = "tandem-mavlink: the MAVLink/UDP bridge for QGroundControl, MAVProxy, MAVSDK"


def add_arguments(parser) -> None:
    """``up`` and ``demo``'s stack options (their defaults are :class:`StackOptions`'; each
    command adds its own tandem-mavlink switch: ``up`` starts it, ``demo`` does not)."""
    parser.add_argument("--controller", choices=sorted(CONTROLLER_IDS), help="control law")
    parser.add_argument(
        "--preset",
        default=None,
        help="controller.toml and timing.toml preset for sim and fc: paper (the paper's MPC, "
        "5 Hz rotor speeds held), held (the default MPC without the inner loop)",
    )
    parser.add_argument(
        "--speed", type=float, default=None, help="lockstep speed factor (0 = as fast as possible)"
    )
    parser.add_argument("--log-dir", default=None, help="write each node's log here")
    parser.add_argument(
        "--start-timeout",
        type=float,
        default=StackOptions.start_timeout_s,
        help="seconds to wait for every node's heartbeat (default 30; a first start, its numba "
        f"kernels not compiled yet, waits {first_start.COMPILE_ALLOWANCE_S:.0f} s more and says so)",
    )


def preflight(o: StackOptions, say: Say = eprint) -> None:
    """Before anything starts (nothing is created or spawned when this raises): every config
    file checked with its process's schema (ConfigError, exit 2) and the stack's ports free
    (NoLink, exit 3: another stack holds them); ports of the optional nodes only warned of."""
    preset = o.preset
    preflight_checks.check_config(o.config, preset)
    offset = ports.port_offset(o.port_offset)
    viewer = o.viewer_port + offset if o.viewer else None
    mavlink = o.mavlink
    required, optional = preflight_checks.taken_ports(o.config, mavlink, viewer, offset)
    if required:
        raise NoLink(
            f"port {', '.join(required)} in use: another stack? (stop it, or move this one's "
            "ports: --port-offset N)"
        )
    for taken in optional:
        say(f"warning: port {taken} in use: that node may not start")


def start_stack(o: StackOptions, stack: launcher.Stack, say: Say = eprint) -> tuple[float, bool]:
    """sim and fc (required), the recorder (restarted: its failure never stops a flight),
    tandem-mavlink (optional: its UDP ports may be taken) and, with ``--viewer``, Rerun's web
    viewer the recorder streams to. Checks the config and the ports first (:func:`preflight`),
    then creates the bus key ring when security needs one. Returns (start timeout s, first
    start): ``--start-timeout``, longer while the nodes' kernels are not compiled yet."""
    preflight(o, say)
    sensors = load_timing(o.config, o.preset).sensors == "simulated"
    started = first_start.start_timeout(o.start_timeout_s, sensors, say)
    ring, created = ensure_local_keyring(o.config)
    if created:
        say(f"tandem-gcs: created key ring {ring} (keys for {len(created)} identities)")
    mode = "realtime" if o.realtime else None
    common = launcher.node_args(o.config, mode, o.speed)
    config = ["--config", o.config] if o.config else []
    preset_args = ["--preset", o.preset] if o.preset else []
    offset = ports.port_offset(o.port_offset)
    if offset:
        say(f"ports moved by {offset} (--port-offset): other commands need it too")
    env = {role: ports.node_env(o.config, role, offset) for role in ("simulator", "flight")}
    stack.start("sim", "tandem-sim", [*common, *preset_args], env=env["simulator"], loop=True)
    fc_args = ["run", *common, *preset_args]
    fc_args += ["--controller", o.controller] if o.controller else []
    stack.start("fc", "tandem-fc", fc_args, env=env["flight"], loop=True)
    record = list(config)
    if o.viewer:
        web = o.viewer_port + offset
        viewer = ["--serve-web", "--bind", "127.0.0.1", "--web-viewer-port"]
        viewer += [str(web), "--port", str(web + 1)]
        stack.start("viewer", rerun_binary(), viewer, policy=launcher.OPTIONAL, stop_last=True)
        grpc = f"rerun+http://127.0.0.1:{web + 1}/proxy"
        record += ["--connect", grpc]
        say(f"viewer: http://127.0.0.1:{web}/?url={grpc} (Rerun's web viewer, live)")
    stack.start(
        "recorder",
        "tandem-recorder",
        record,
        policy=launcher.RESTART,
        env=ports.node_env(o.config, "recorder", offset),
    )
    if o.mavlink:
        bridge = list(common)
        udp = preflight_checks.mavlink_ports(o.config, offset) if offset else None
        if udp is not None:
            bridge += ["--gcs-port", str(udp[1]), "--api-port", str(udp[2])]
        mav_env = ports.node_env(o.config, None, offset)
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
        wait_heard(stack, alive, timeout_s, stop=stop, on_wait=waiting)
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


def up(o: StackOptions, say: Say = eprint) -> int:
    """Start the stack, say "stack up" once each of its nodes answers, supervise it until
    Ctrl-C / SIGTERM (exit 0) or a required node dies (exit 3, the node and its error named,
    also on the bus for a ``fly`` running against this stack)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    code = EXIT_OK
    with launcher.Stack(Path(o.log_dir) if o.log_dir else None) as stack:
        started = start_stack(o, stack, say)
        with StackWatch(o.config, ports.port_offset(o.port_offset)) as watch:
            wait_stack(watch.alive, stack, started, stop)
            if not stop.is_set():
                say("stack up: " + ", ".join(f"{n} (pid {p.pid})" for n, p in stack.procs.items()))
            refusals = RefusalNotices(load_bus_config(o.config, verify_keyring=False).keyring_path)
            while not stop.is_set():
                for line in stack.supervise():
                    say(line)
                for name in list(stack.children):
                    label = LABELS.get(name, f"tandem-{name}")
                    for line in refusals.notices(label, stack.new_lines(name)):
                        say(line)
                if stack.dead():
                    name, died = next(iter(stack.dead().items()))
                    how = f"exited {died}"
                    if died < 0:
                        how += f" ({signal.Signals(-died).name})"
                    text = f"{LOST_TEXT}tandem-{name} {how}; stopping the stack"
                    watch.say(mav.MAV_SEVERITY_CRITICAL, text)
                    say(f"{text}; its last words:\n{stack.log_error(name)}")
                    code = EXIT_NO_LINK
                    break
                stop.wait(0.2)
        codes = stack.stop()
    say("stack down: " + ", ".join(f"{n} exit {c}" for n, c in codes.items()))
    return code
