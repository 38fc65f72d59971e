"""The telemetry recorder node (``tandem-gcs record``): every tandem message into Rerun.

Files, one per flight: the ground announces each flight with a STATUSTEXT
``FLIGHT <trajectory> <controller> <duration_s> <blend_s>``
before starting it (:mod:`messages.announce`). The recorder then closes its current file, opens
``<out>/<UTC timestamp>-<trajectory>-<controller>.rrd`` and answers with a STATUSTEXT
``RECORDING <path>`` (the ``recording`` field of ``fly``'s summary; an announcement wakes the
writer, so the answer does not wait for its batch window). The file is closed
``flight_tail_s`` after the mission ends (the fc leaves MISSION or the simulator diverges),
at a ground station's MAV_CMD_TANDEM_RESET or LOAD_CASE after that end (a warm campaign
stack's next case: it goes into the next file), at the next announcement or when the recorder
stops, whichever comes first. Its segments are merged in the background (the writer goes on
with the next flight meanwhile) and then the recorder says ``RECORDED <path>``. Messages heard while no flight file is open are held
(at most ``hold_max_messages``) and go into the next flight's file, or into
``<timestamp>-idle.rrd`` when the hold is full or at exit. ``--name NAME``: one file
``<out>/NAME.rrd`` for the whole session, no rotation.

Never losing a flight: a file is written as segments of ``segment_s`` in
``<file>.segments/`` (each a complete .rrd with its footer once the next one starts) and
merged into ``<file>`` when it closes. After a kill -9 the closed segments verify and the open
one is readable up to its last flush. A recorder restarted in flight (``up`` restarts it)
continues the flight's folder written in the last ``RESUME_WITHIN_S`` (same file, same
recording; ``RESUMED <path>``): the flight stays one file, the time no recorder ran is a
warning in its log and counted in ``static/recording`` (``gaps``, ``gap_s``). Older folders
are merged into ``<file>`` with ``end = "recovered"`` (a cut recording), ``RECOVERED <path>``.
A file that cannot be written makes the recorder unhealthy: a CRITICAL STATUSTEXT, no more
heartbeats, exit 4.

Every message is logged raw under ``bus/<sysid>/<compid>/<NAME>`` (AnyValues, one row per
message; timeline ``msg_seq`` = arrival order, ``sim_time`` = simulator time, ``wall_time``):
that is what ``report`` reads back. Views for people: ``world/...`` (3D scene), ``plots/...``
(time series), ``log`` (text). Static data under ``static/``. The writer takes the messages
in batches (``batch_s``) and sends each entity's rows of a batch as columns
(``send_columns``), so its cost per message is small and flat. The bus callback only puts
messages on a bounded queue (``queue_max_messages``; overflow is counted, never unbounded
memory). Count in = count logged + dropped is reported at exit (log line on stderr and a
STATUSTEXT); drops (bus and recorder) are also published as TANDEM_BUS_DROPS.
"""

from __future__ import annotations

import collections
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from datetime import UTC, datetime
from pathlib import Path

from common.config import ConfigError
from messages import keys
from messages.announce import parse_announcement, recorded_text, recording_text
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.statustext import StatustextAssembler, StatustextIds
from messages.vocabulary import Mode, SimStatus
from recorder.config import RecorderConfig, load_recorder_config
from recorder.segments import (
    SEGMENTS_SUFFIX,
    RecorderWriteError,
    last_written,
    recover_segments,
    resumable,
)
from recorder.views import FlightLog

LOG = logging.getLogger("tandem.recorder")
EXIT_OK, EXIT_NOT_ALL_LOGGED, EXIT_PORT_TAKEN, EXIT_WRITE_ERROR = 0, 1, 3, 4
NODE_NAMES = {1: "fc", 25: "sim", 190: "gcs", 191: "rec"}
RECORDER_DROP_REASONS = ("backlog_full", "stop_deadline")  # the recorder's own, beside the bus's
BUS_POLL_S = 0.02  # s: the recorder takes its frames from the bus in blocks (messages.bus poll_s):
# one thread wake-up per 20 ms instead of one per frame (half its receive CPU, measured)


RUN_AS_ENV = "TANDEM_RECORDER_USER"  # "uid:gid": started as root, own the folder, run as them
HOST_DIR_ENV = "TANDEM_RECORDINGS_HOST_DIR"  # the output folder's path on the host


class Recorder:
    """Bus callbacks enqueue; one writer thread logs batches in arrival order, rotates files."""

    def __init__(
        self,
        bus,
        static: dict,
        cfg: RecorderConfig,
        out_dir,
        name=None,
        connect_url=None,
        host_dir=None,
    ):
        """``out_dir`` None: no file (viewer only); ``name``: one file ``<out_dir>/<name>.rrd``;
        ``host_dir``: where ``out_dir`` is on the host (a container's bind mount) for the paths
        the recorder announces."""
        self.host_dir = host_dir
        self.bus = bus
        self.static = static
        self.cfg = cfg
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.name = name
        self.connect_url = connect_url
        self.count_in = 0
        self.count_logged = 0
        self.drops: collections.Counter = collections.Counter()  # the recorder's own reasons
        self.files: list[Path] = []
        self.error: str | None = None  # a write error: the recorder is unhealthy
        self._queue: deque = deque()  # (msg, seq, wall); bounded in on_message
        self._texts = StatustextAssembler()
        self._held: list = []  # (msg, seq, wall) while no flight file is open
        self._log: FlightLog | None = None
        # None, "announced", "mission", "resumed" (a dead recorder's flight), ("ended", wall)
        self._flight_state: str | tuple[str, float] | None = None
        self._lock = threading.Lock()
        self._text_ids = StatustextIds()
        self._controller = "unknown"  # control law of the last controller status heard
        self._plant = None  # the simulator's last TANDEM_PLANT: static in every file
        self._stop = threading.Event()
        self._wake = threading.Event()  # a ground announcement or command: write at once
        self._merges: list[threading.Thread] = []  # closed files merging in the background
        self._merge_errors: list[str] = []
        self._publish_lock = threading.Lock()  # texts from the writer and the merges
        self._beat_now = threading.Event()  # a ground station asked for the heartbeat (status)
        self._stop_deadline = None
        self._gap_from: float | None = None  # resumed: wall time of the dead recorder's last
        self.healthy = threading.Event()
        self.healthy.set()

    def start(self) -> None:
        """Recover the files a dead recorder left, open the fixed file if any (may raise)."""
        if self.out_dir is not None:
            try:
                self.out_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecorderWriteError(f"cannot create {self.out_dir}: {exc}") from None
            resume = resumable(self.out_dir, time.time()) if self.name is None else None
            for path in recover_segments(self.out_dir, keep=resume):
                LOG.warning("recovered %s (its recorder died)", path)
                self.publish_text(mav.MAV_SEVERITY_WARNING, f"RECOVERED {self.shown(path)}")
            if resume is not None:
                self._resume(resume)
                return
        if self.out_dir is None:
            self._open(None)
        elif self.name is not None:
            self._open(self.out_dir / f"{self.name}.rrd")

    def _resume(self, seg_dir: Path) -> None:
        """Continue the flight file whose recorder died in flight (killed, restarted by ``up``):
        same file, same recording, after its last segment; the gap is noted in the file at the
        first message (:meth:`FlightLog.gap`) and counted in ``static/recording``."""
        path = seg_dir.with_name(seg_dir.name.removesuffix(SEGMENTS_SUFFIX))
        rid = (seg_dir / "recording_id").read_text().strip()
        self._gap_from, seq = last_written(seg_dir)
        self._log = FlightLog(
            path, self.connect_url, self.static, self.cfg, resume_id=rid, seq_base=seq + 1
        )
        self._flight_state = "resumed"
        LOG.warning("resumed %s (its recorder died in flight)", path)
        self.publish_text(mav.MAV_SEVERITY_WARNING, f"RESUMED {self.shown(path)}")

    def shown(self, path: Path) -> str:
        """``path`` as its user sees it: under ``host_dir`` when the output folder is a mount."""
        if self.host_dir is not None and self.out_dir is not None:
            try:
                return str(Path(self.host_dir) / path.resolve().relative_to(self.out_dir.resolve()))
            except ValueError:
                pass
        return str(path.resolve())

    def on_message(self, msg, key) -> None:
        """Bus callback (Zenoh thread): stamp arrival order and wall time, enqueue; a
        ground station's request for the heartbeat (``status``) wakes the heartbeat thread."""
        if (
            msg.get_type() == "COMMAND_LONG"
            and msg.command == mav.MAV_CMD_REQUEST_MESSAGE
            and msg.param1 == mav.MAVLINK_MSG_ID_HEARTBEAT
            and (msg.target_system, msg.target_component) == tuple(keys.RECORDER)
        ):
            self._beat_now.set()
        if msg.get_srcComponent() == keys.GROUND_STATION.compid and msg.get_type() in (
            "STATUSTEXT",
            "COMMAND_LONG",
        ):
            self._wake.set()
        with self._lock:
            seq = self.count_in
            self.count_in += 1
            if len(self._queue) >= self.cfg.queue_max_messages:
                self.drops["backlog_full"] += 1
                return
        self._queue.append((msg, seq, time.time()))

    def _open(self, path: Path | None) -> None:
        self._close("next_flight")
        self._log = FlightLog(path, self.connect_url, self.static, self.cfg)
        if self._plant is not None:
            self._log.plant(self._plant)
        if path is not None:
            LOG.info("recording to %s", path)

    def _close(self, end: str) -> None:
        """Close the current file: nothing more goes into it; its segments are merged in the
        background (``RECORDED <path>`` then), the writer goes on at once."""
        if self._log is None:
            return
        log, self._log = self._log, None
        self._flight_state = None
        if log.path is not None:
            self.files.append(log.path)  # in the order they closed
        merge = threading.Thread(target=self._finish, args=(log, end), name="recorder-merge")
        self._merges = [m for m in self._merges if m.is_alive()] + [merge]
        merge.start()

    def _finish(self, log: FlightLog, end: str) -> None:
        """(A merge thread) the closed file's last batch, its merge, ``RECORDED <path>``; a
        write error is the writer's to raise (:meth:`_check_merges`)."""
        try:
            path = log.close(end)
        except RecorderWriteError as exc:
            self._merge_errors.append(str(exc))
            self._wake.set()
            return
        if path is not None:
            LOG.info("recorded %s", path)
            self.publish_text(mav.MAV_SEVERITY_INFO, recorded_text(self.shown(path)))

    def _check_merges(self, wait: bool = False) -> None:
        """Raise a background merge's write error (after waiting for every merge)."""
        if wait:
            for merge in self._merges:
                merge.join()
        if self._merge_errors:
            raise RecorderWriteError(self._merge_errors[0])

    def _ends_tail(self, msg, name: str) -> bool:
        """A ground station's RESET or LOAD_CASE during a flight's tail (a warm campaign
        stack's next case): the flight's file closes before it."""
        return (
            name == "COMMAND_LONG"
            and isinstance(self._flight_state, tuple)
            and msg.get_srcComponent() == keys.GROUND_STATION.compid
            and msg.command in (mav.MAV_CMD_TANDEM_RESET, mav.MAV_CMD_TANDEM_LOAD_CASE)
        )

    def _write(self, msg, seq, wall) -> None:
        assert self._log is not None  # called with a file open
        if self._gap_from is not None:
            self._log.gap(self._gap_from, wall, seq)
            self._gap_from = None
        self._log.log(msg, seq, wall)
        self.count_logged += 1

    def _handle(self, msg, seq, wall) -> None:
        text: str | None = None
        sender: tuple[int, int] | None = None
        name = msg.get_type()
        if name == "STATUSTEXT":
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            text = self._texts.add(msg, sender)
        elif name == "TANDEM_CONTROLLER_STATUS":
            self._controller = CONTROLLER_NAMES.get(msg.controller, self._controller)
        elif name == "TANDEM_PLANT":
            self._plant = msg
            if self._log is not None:
                self._log.plant(msg)
        if self._ends_tail(msg, name):
            self._close("closed")
        flight = parse_announcement(text) if text and sender == tuple(keys.GROUND_STATION) else None
        if flight is not None and flight["controller"] not in CONTROLLER_NAMES.values():
            flight["controller"] = self._controller  # the ground did not know: the fc's last word
        if flight is not None and self.name is None:
            stamp = datetime.fromtimestamp(wall, UTC).strftime("%Y%m%dT%H%M%S.%fZ")
            stem = f"{stamp}-{flight['trajectory']}-{flight['controller']}.rrd"
            self._open(None if self.out_dir is None else self.out_dir / stem)
            self._flight_state = "announced"
            if self._plant is None:
                self._request_plant()
            for held in self._held:
                self._write(*held)
            self._held = []
        if self._log is None:
            self._held.append((msg, seq, wall))
            if len(self._held) >= self.cfg.hold_max_messages:
                self._flush_held()
            return
        self._write(msg, seq, wall)
        if text is not None and sender is not None:  # a text has its sender
            who = NODE_NAMES.get(sender[1], str(sender[1]))
            self._log.text(text, msg.severity, who, seq, wall)
        if flight is not None:
            self._log.announce(flight, seq)
            path = self._log.path
            self.publish_text(
                mav.MAV_SEVERITY_INFO, recording_text(self.shown(path) if path else "")
            )
        self._follow_flight(msg, name, wall)

    def _follow_flight(self, msg, name: str, wall: float) -> None:
        """Mission started -> ended (mode left MISSION, or the sim diverged): close after a tail.
        A resumed file: the mission goes on (MISSION) or ended while no recorder ran."""
        state = self._flight_state
        if state is None or self.name is not None:
            return
        if (
            name == "TANDEM_CONTROLLER_STATUS"
            and msg.get_srcComponent() == keys.FLIGHT_CONTROLLER.compid
        ):
            if msg.mode == Mode.MISSION and state in ("announced", "resumed"):
                self._flight_state = "mission"
            elif msg.mode != Mode.MISSION and state in ("mission", "resumed"):
                self._flight_state = ("ended", wall)
        elif name == "TANDEM_SIM_STATE" and msg.sim_status == SimStatus.DIVERGED:
            if state in ("announced", "mission", "resumed"):
                self._flight_state = ("ended", wall)

    def _tail_done(self, now_wall: float) -> bool:
        state = self._flight_state
        return isinstance(state, tuple) and now_wall - state[1] >= self.cfg.flight_tail_s

    def _flush_held(self) -> None:
        if self.out_dir is None:
            self._open(None)
        else:
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
            self._open(self.out_dir / f"{stamp}-idle.rrd")
        held, self._held = self._held, []
        for item in held:
            self._write(*item)

    def _request_plant(self) -> None:
        """Ask the simulator for its TANDEM_PLANT (it is sent once at its start)."""
        self.bus.publish(
            mav.MAVLink_command_long_message(
                *keys.SIMULATOR,
                mav.MAV_CMD_REQUEST_MESSAGE,
                0,
                mav.MAVLINK_MSG_ID_TANDEM_PLANT,
                0,
                0,
                0,
                0,
                0,
                0,
            )  # fmt: skip
        )

    def publish_text(self, severity: int, text: str) -> None:
        with self._publish_lock:
            for m in self._text_ids.messages(severity, text):
                self.bus.publish(m)

    def run(self) -> None:
        """Write batches until :meth:`stop`, drain (at most ``stop_drain_s``), close the file.

        A write error ends the loop at once: :attr:`error` says why, no more heartbeats.
        """
        beat = threading.Thread(target=self._heartbeat_loop, daemon=True)
        beat.start()
        try:
            self._loop()
            self._drain()
            if self._held:
                self._flush_held()
            self._close("recorder_stop")
            self._check_merges(wait=True)
        except RecorderWriteError as exc:
            self._fail(str(exc))
        self.stop()
        beat.join(timeout=2.0)

    def _fail(self, why: str) -> None:
        self.error = why
        self.healthy.clear()
        LOG.error("write error: %s", why)
        self.publish_text(mav.MAV_SEVERITY_CRITICAL, f"recorder write error: {why}")

    def _loop(self) -> None:
        while True:
            self._wake.wait(self.cfg.batch_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            self.step()

    def step(self) -> None:
        """One batch: every message queued until now into the current file (or held), its
        flush, and a file whose flight has ended closed. Raises RecorderWriteError."""
        self._check_merges()
        for _ in range(len(self._queue)):  # this batch: what arrived until now
            self._handle(*self._queue.popleft())
        if self._log is not None:
            self._log.flush()
            if self._tail_done(time.time()):
                self._close("closed")

    def _drain(self) -> None:
        deadline = time.monotonic() + self.cfg.stop_drain_s
        n = 0
        while time.monotonic() < deadline:
            try:
                item = self._queue.popleft()
            except IndexError:
                break
            self._handle(*item)
            n += 1
            if n % 2000 == 0 and self._log is not None:
                self._log.flush()
        left = len(self._queue)
        if left:
            with self._lock:
                self.drops["stop_deadline"] += left
            LOG.warning("stop: %d queued messages not written (stop_drain_s)", left)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._beat_now.set()

    def _heartbeat_loop(self) -> None:
        """HEARTBEAT every period, or at once when asked; the drop counters due go first, and
        all of them before an asked-for heartbeat (a ``status`` then has them all)."""
        period = 1.0 / self.cfg.heartbeat_rate_hz
        last_drops: dict = {}
        next_drops = 0.0
        while not self._stop.is_set() and self.healthy.is_set():
            if self._beat_now.is_set() or time.monotonic() >= next_drops:
                last_drops = self.publish_drops(last_drops)
                next_drops = time.monotonic() + self.cfg.drops_period_s
            self._beat_now.clear()
            self.bus.publish(
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER,
                    mav.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mav.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self._beat_now.wait(period)

    def drop_counts(self) -> dict[str, dict[str, int]]:
        """{key: {reason: count}}: the bus's drops and the recorder's own (key ``recorder``)."""
        counts = dict(self.bus.drops)
        with self._lock:
            own = {r: c for r, c in self.drops.items() if c}
        if own:
            counts["recorder"] = own
        return counts

    def publish_drops(self, last: dict) -> dict:
        """Publish TANDEM_BUS_DROPS for each (key, reason) with a count (every call, so a
        ``status`` that listens a second hears them all); the counts."""
        counts = drop_counts_flat(self.drop_counts())
        for (k, reason), n in counts.items():
            if n:
                self.bus.publish(bus_drops_message(k, reason, n))
        return counts

    def report(self) -> str:
        files = ", ".join(str(f) for f in self.files) or "(none)"
        dropped = sum(self.drops.values())
        return (
            f"recorder: {self.count_in} in, {self.count_logged} logged, {dropped} dropped, "
            f"files {files}"
        )


def run_as(spec: str, out_dir: Path) -> None:
    """Started as root (a container): create ``out_dir``, give it to uid:gid ``spec`` when root
    owns it (a folder the container engine created), then drop to that user for good."""
    try:
        uid, gid = (int(x) for x in spec.split(":"))
    except ValueError:
        raise ConfigError(f"{RUN_AS_ENV}={spec!r}: expected uid:gid") from None
    if os.geteuid() != 0:
        return  # already someone: nothing to give away
    out_dir.mkdir(parents=True, exist_ok=True)
    if out_dir.stat().st_uid == 0:
        os.chown(out_dir, uid, gid)
        LOG.info("gave %s to %d:%d", out_dir, uid, gid)
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)


def drop_counts_flat(counts: dict[str, dict[str, int]]) -> dict[tuple[str, str], int]:
    return {(k, r): n for k, reasons in counts.items() for r, n in reasons.items()}


def bus_drops_message(key: str, reason: str, count: int):
    """TANDEM_BUS_DROPS: cumulative count of frames dropped on ``key`` for ``reason``."""
    return mav.MAVLink_tandem_bus_drops_message(
        int(time.time() * 1e6), min(count, 2**32 - 1), reason.encode()[:16], key.encode()[:64]
    )


def run_record(args) -> int:
    """``tandem-gcs record``: run until SIGINT/SIGTERM; exit 0 when every message was logged,
    1 when some were dropped, 3 when its bus endpoint is taken, 4 on a write error. With
    ``TANDEM_PORT_OFFSET`` (or ``--port-offset``) and no endpoints of its own in the
    environment it joins the stack moved by that offset."""
    from common.bounds import load_bounds
    from common.config import resolve_config_dir
    from common.vehicle import load_vehicle
    from messages import ports
    from messages.bus import Bus
    from messages.codec import Codec
    from messages.config import CONNECT_ENV, LISTEN_ENV, load_bus_config

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    config_dir = resolve_config_dir(args.config)
    cfg = load_recorder_config(config_dir)
    static = {
        "vehicle": load_vehicle(config_dir),
        "bounds": load_bounds(config_dir),
        "config_files": {p.stem: p.read_text() for p in sorted(config_dir.glob("*.toml"))},
    }
    bus_cfg = load_bus_config(config_dir, node="recorder")
    offset = ports.port_offset(args.port_offset)
    if offset:  # a hand-run recorder beside a moved stack: bus.toml's endpoints moved, not
        # those the environment gives (`up` gives its own recorder its moved endpoints so)
        moved = ports.shifted(bus_cfg, offset)
        bus_cfg = bus_cfg.with_endpoints(
            listen=bus_cfg.listen if os.environ.get(LISTEN_ENV) else moved.listen,
            connect=bus_cfg.connect if os.environ.get(CONNECT_ENV) else moved.connect,
        )
    if args.bus_connect:
        bus_cfg = bus_cfg.with_endpoints(connect=tuple(args.bus_connect.split(",")))
    out_dir = None if args.no_file else Path(args.out or cfg.out_dir)
    if out_dir is not None and os.environ.get(RUN_AS_ENV):
        run_as(os.environ[RUN_AS_ENV], out_dir)
    try:
        bus = Bus(bus_cfg, Codec(*keys.RECORDER), poll_s=BUS_POLL_S)
    except Exception as exc:  # zenoh.ZError: e.g. another recorder listens there
        if "Address already in use" not in str(exc):
            raise
        print(
            f"tandem-gcs record: the recorder's endpoint {', '.join(bus_cfg.listen)} is in use "
            "(a stack's recorder runs there? a second one needs TANDEM_BUS_LISTEN set to a "
            "free endpoint)",
            file=sys.stderr,
        )
        return EXIT_PORT_TAKEN
    recorder = Recorder(
        bus,
        static,
        cfg,
        out_dir,
        name=args.name,
        connect_url=args.connect,
        host_dir=os.environ.get(HOST_DIR_ENV) or None,
    )
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    try:
        recorder.start()
    except RecorderWriteError as exc:
        recorder._fail(str(exc))  # (logs it on stderr)
        time.sleep(0.2)  # let the STATUSTEXT leave
        bus.close()
        return EXIT_WRITE_ERROR
    subscription = bus.subscribe(None, recorder.on_message)
    writer = threading.Thread(target=recorder.run, name="recorder-writer")
    writer.start()
    while not stopping.wait(0.2) and writer.is_alive():
        pass
    subscription.close()  # first: nothing arrives after the writer's final drain
    recorder.stop()
    writer.join()
    line = recorder.report()
    print(line, file=sys.stderr, flush=True)
    recorder.publish_text(mav.MAV_SEVERITY_INFO, line)
    recorder.publish_drops({})
    bus.close()  # (its close_linger lets the last frames leave)
    if recorder.error is not None:
        print(f"tandem-gcs record: write error: {recorder.error}", file=sys.stderr, flush=True)
        return EXIT_WRITE_ERROR
    return EXIT_OK if recorder.count_in == recorder.count_logged else EXIT_NOT_ALL_LOGGED
