"""The telemetry recorder's shell (``tandem-gcs record``): every tandem message into Rerun.

The bus callback only puts messages on a bounded queue (``queue_max_messages``; overflow is
counted, never unbounded memory); the writer thread takes them in batches (``batch_s``) through
the file rotation (:class:`recorder.rotation.Rotation`, pure: messages in, actions out) and
carries out its actions on the files (:class:`recorder.views.FlightLog`, segments on disk
:mod:`recorder.segments`). The process around it (arguments, bus, privileges, signals) is
:mod:`recorder.__main__`.

Files, one per flight: ``<out>/<UTC timestamp>-<trajectory>-<controller>.rrd`` from the
ground's announcement (answered ``RECORDING <path>``, the ``recording`` field of ``fly``'s
summary: an announcement wakes the writer, so the answer does not wait for its batch window)
to ``flight_tail_s`` after the mission's end; then merged in the background (the writer goes
on with the next flight) and ``RECORDED <path>``. Between flights messages are held for the
next one, or go into ``<timestamp>-idle.rrd``; ``--name NAME``: one file, no rotation. A
recorder restarted in flight continues its file (``RESUMED``), older folders are recovered
(``RECOVERED <path>``). A file that cannot be written makes the recorder unhealthy: a
CRITICAL STATUSTEXT, no more heartbeats, exit 4. Count in = count logged + dropped is
reported at exit (stderr and a STATUSTEXT); drops (bus and recorder) go out as
TANDEM_BUS_DROPS.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections import deque
from pathlib import Path

from messages import keys
from messages.announce import recorded_text, recording_text
from messages.dialect import mavlink as mav
from messages.drops import drops_messages
from messages.statustext import StatustextIds
from recorder.config import RecorderConfig
from recorder.merges import BackgroundMerges
from recorder.rotation import (
    Action,
    Announce,
    Close,
    Item,
    LogText,
    Open,
    RequestPlant,
    Rotation,
    Write,
    WritePlant,
)
from recorder.segments import (
    SEGMENTS_SUFFIX,
    RecorderWriteError,
    last_written,
    recover_segments,
    resumable,
)
from recorder.views import FlightLog

LOG = logging.getLogger("tandem.recorder")


class Recorder:
    """Bus callbacks enqueue; one writer thread takes batches in arrival order through the
    file rotation (:class:`recorder.rotation.Rotation`) and carries out its actions."""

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
        self._queue: deque[Item] = deque()  # bounded in on_message
        self._rotation = Rotation(cfg.hold_max_messages, cfg.flight_tail_s, fixed=name is not None)
        self._log: FlightLog | None = None
        self._lock = threading.Lock()
        self._text_ids = StatustextIds()
        self._stop = threading.Event()
        self._wake = threading.Event()  # a ground announcement or command: write at once
        self._merges = BackgroundMerges(self._recorded, self._wake.set)  # closed files
        self._publish_lock = threading.Lock()  # texts from the writer and the merges
        self._beat_now = threading.Event()  # a ground station asked for the heartbeat (status)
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
        if self.out_dir is None or self.name is not None:
            self._open(None if self.out_dir is None else f"{self.name}.rrd")
            self._rotation.started(resumed=False)

    def _resume(self, seg_dir: Path) -> None:
        """Continue the flight file whose recorder died in flight (killed, restarted by ``up``):
        same file, same recording, after its last segment, numbered after every message it
        may have written; the gap is noted in the file at the first message
        (:meth:`FlightLog.gap`) and counted in ``static/recording``."""
        path = seg_dir.with_name(seg_dir.name.removesuffix(SEGMENTS_SUFFIX))
        rid = (seg_dir / "recording_id").read_text().strip()
        self._gap_from, seq = last_written(seg_dir)
        self._log = FlightLog(
            path, self.connect_url, self.static, self.cfg, resume_id=rid, seq_base=seq + 1
        )
        self._rotation.started(resumed=True)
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

    # ------------------------------------------------------------- the actions
    def _apply(self, actions: list[Action]) -> None:
        """Carry out the rotation's actions, in order (a file is open for those that write)."""
        for action in actions:
            match action:
                case Write(item):
                    self._write(*item)
                case Open(name):
                    self._open(name)
                case Close(end):
                    self._close(end)
                case WritePlant(msg):
                    assert self._log is not None
                    self._log.plant(msg)
                case RequestPlant():
                    self._request_plant()
                case LogText(text, severity, who, seq, wall_s):
                    assert self._log is not None
                    self._log.text(text, severity, who, seq, wall_s)
                case Announce(flight, seq):
                    assert self._log is not None
                    self._log.announce(flight, seq)
                    path = self._log.path
                    shown = self.shown(path) if path else ""
                    self.publish_text(mav.MAV_SEVERITY_INFO, recording_text(shown))

    def _open(self, name: str | None) -> None:
        """The current file: ``<out_dir>/<name>`` (none without an output folder)."""
        path = None if self.out_dir is None or name is None else self.out_dir / name
        self._log = FlightLog(path, self.connect_url, self.static, self.cfg)
        if path is not None:
            LOG.info("recording to %s", path)

    def _close(self, end: str) -> None:
        """Close the current file: nothing more goes into it; its segments are merged in the
        background (``RECORDED <path>`` then), the writer goes on at once."""
        log, self._log = self._log, None
        assert log is not None
        if log.path is not None:
            self.files.append(log.path)  # in the order they closed
        self._merges.start(log, end)

    def _recorded(self, path: Path) -> None:
        LOG.info("recorded %s", path)
        self.publish_text(mav.MAV_SEVERITY_INFO, recorded_text(self.shown(path)))

    def _write(self, msg, seq, wall) -> None:
        assert self._log is not None  # called with a file open
        if self._gap_from is not None:
            self._log.gap(self._gap_from, wall, seq)
            self._gap_from = None
        self._log.log(msg, seq, wall)
        self.count_logged += 1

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

    # ---------------------------------------------------------------- the loop
    def run(self) -> None:
        """Write batches until :meth:`stop`, drain (at most ``stop_drain_s``), close the file.

        A write error ends the loop at once: :attr:`error` says why, no more heartbeats.
        """
        beat = threading.Thread(target=self._heartbeat_loop, daemon=True)
        beat.start()
        try:
            self._loop()
            self._drain()
            self._apply(self._rotation.stopped(time.time()))
            self._merges.check(wait=True)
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

    def _handle(self, item: Item) -> None:
        msg, seq, wall_s = item
        self._apply(self._rotation.heard(msg, seq, wall_s, now_wall_s=time.time()))

    def step(self) -> None:
        """One batch: every message queued until now into the current file (or held), its
        flush, and a file whose flight has ended closed. Raises RecorderWriteError."""
        self._merges.check()
        for _ in range(len(self._queue)):  # this batch: what arrived until now
            self._handle(self._queue.popleft())
        if self._log is not None:
            self._log.flush()
            self._apply(self._rotation.tail_done(time.time()))

    def _drain(self) -> None:
        deadline = time.monotonic() + self.cfg.stop_drain_s
        n = 0
        while time.monotonic() < deadline:
            try:
                item = self._queue.popleft()
            except IndexError:
                break
            self._handle(item)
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
        next_drops = 0.0
        while not self._stop.is_set() and self.healthy.is_set():
            if self._beat_now.is_set() or time.monotonic() >= next_drops:
                self.publish_drops()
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
                )  # fmt: skip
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

    def publish_drops(self) -> None:
        """TANDEM_BUS_DROPS for each (key, reason) with a count (every call, so a ``status``
        that listens a second hears them all)."""
        for msg in drops_messages(self.drop_counts()):
            self.bus.publish(msg)

    def report(self) -> str:
        files = ", ".join(str(f) for f in self.files) or "(none)"
        dropped = sum(self.drops.values())
        return (
            f"recorder: {self.count_in} in, {self.count_logged} logged, {dropped} dropped, "
            f"files {files}"
        )
