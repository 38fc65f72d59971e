"""The telemetry recorder node (``tandem-gcs record``): every tandem message into Rerun.

Files, one per flight: the ground announces each flight with a STATUSTEXT
``FLIGHT <trajectory> <controller> <duration_s> <blend_s>``
before starting it (:mod:`ground.announce`). The recorder then closes its current file, opens
``<out>/<UTC timestamp>-<trajectory>-<controller>.rrd`` and answers with a STATUSTEXT
``RECORDING <path>`` (the ``recording`` field of ``fly``'s summary). The file is closed
``flight_tail_s`` after the mission ends (the fc leaves MISSION or the simulator diverges),
at the next announcement or when the recorder stops, whichever comes first, and the
recorder says ``RECORDED <path>``. Messages heard while no flight file is open are held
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
import dataclasses
import fcntl
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
import pyarrow as pa
import rerun as rr

from common.bounds import StateBounds
from common.config import ConfigError
from common.vehicle import VehicleParams
from ground.announce import parse_announcement, recorded_text, recording_text
from ground.blueprint import default_blueprint
from ground.launcher import rerun_binary
from ground.recorder_config import RecorderConfig, load_recorder_config
from ground.rrd_reader import SEGMENTS_SUFFIX
from messages import keys
from messages.columns import wire_columns
from messages.dialect import CONTROLLER_NAMES
from messages.dialect import mavlink as mav
from messages.mission import decode_waypoint
from messages.state import cable_angles, euler_zyx
from messages.statustext import StatustextAssembler, StatustextIds
from messages.vocabulary import Mode, QpStatus, SimStatus, name_of

LOG = logging.getLogger("tandem.recorder")
LIVE_FLUSH_TIMEOUT_S = 1.0  # for a live viewer (loopback) to take what is left at the stop
APP_ID = "tandem"
EXIT_OK, EXIT_NOT_ALL_LOGGED, EXIT_PORT_TAKEN, EXIT_WRITE_ERROR = 0, 1, 3, 4
COMPACT_PASSES = 2  # rerun rrd optimize --num-pass: most of the gain, a fraction of the time
TAUT_COLOR, SLACK_COLOR = (40, 200, 80), (230, 50, 50)
SEVERITY_LEVELS = {0: "CRITICAL", 1: "CRITICAL", 2: "CRITICAL", 3: "ERROR", 4: "WARN"}
NODE_NAMES = {1: "fc", 25: "sim", 190: "gcs", 191: "rec"}
RECORDER_DROP_REASONS = ("backlog_full", "stop_deadline")  # the recorder's own, beside the bus's
BUS_POLL_S = 0.02  # s: the recorder takes its frames from the bus in blocks (messages.bus poll_s):
# one thread wake-up per 20 ms instead of one per frame (half its receive CPU, measured)


class RecorderWriteError(RuntimeError):
    """A recording file could not be written (the recorder stops: unhealthy, exit 4)."""


def raw_entity(sysid: int, compid: int, name: str) -> str:
    """Entity path of the raw rows of message ``name`` from sender (sysid, compid)."""
    return f"bus/{sysid}/{compid}/{name}"


def segment_dir(path: Path) -> Path:
    """Where the segments of file ``path`` are written until it closes."""
    return path.with_name(path.name + SEGMENTS_SUFFIX)


def _raw_values(msg) -> dict:
    """Field values of a message: numpy scalars, (k,) arrays or str."""
    out = {}
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        if isinstance(value, bytes):
            value = value.split(b"\0", 1)[0].decode("utf-8", "replace")
        elif isinstance(value, list | tuple):
            value = np.asarray(value, dtype=np.float64 if isinstance(value[0], float) else np.int64)
        elif isinstance(value, float):
            value = np.float64(value)
        elif isinstance(value, int):
            value = np.int64(value)
        out[name] = value
    return out


def _prefixed(prefix: str, values: dict) -> dict:
    return {f"{prefix}.{k}": v for k, v in values.items()}


# ------------------------------------------------------------------------ batches
def time_columns(seq, wall_s, sim_us=None) -> list:
    """Index columns of a batch's rows: ``msg_seq``, ``wall_time`` and (if given) ``sim_time``."""
    cols = [
        rr.TimeColumn("msg_seq", sequence=np.asarray(seq, np.int64)),
        rr.TimeColumn("wall_time", timestamp=np.asarray(wall_s, np.float64)),
    ]
    if sim_us is not None:
        us = np.asarray(sim_us, np.int64).astype("timedelta64[us]")
        cols.append(rr.TimeColumn("sim_time", duration=us))
    return cols


def _rows(values, n: int, k: int = 1) -> pa.ListArray:
    """``n`` rows of ``k`` values each (flat ``values``) as the list array AnyValues takes."""
    offsets = pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(values))


def raw_columns(name: str, cols: dict[str, np.ndarray]) -> list:
    """AnyValues columns ``<name>.<field>`` of a batch's wire columns, one row per
    message: strings for char arrays, float64 / int64 otherwise; an array field of (fixed)
    length k has k values per row."""
    columns = {}
    for field_name, col in cols.items():
        n = len(col)
        key = f"{name}.{field_name}"
        if col.dtype.kind == "S":
            text = [v.split(b"\0", 1)[0].decode("utf-8", "replace") for v in col.tolist()]
            columns[key] = _rows(text, n)
        else:
            dtype = np.float64 if col.dtype.kind == "f" else np.int64
            columns[key] = _rows(col.astype(dtype).ravel(), n, col.shape[1] if col.ndim > 1 else 1)
    return list(rr.AnyValues.columns(**columns))


@dataclass
class _Group:
    """One batch's messages of one kind from one sender, with their times."""

    msgs: list = field(default_factory=list)
    seq: list = field(default_factory=list)
    wall: list = field(default_factory=list)
    sim_us: list = field(default_factory=list)  # None before any simulator time was heard

    def add(self, msg, t: tuple) -> None:
        self.msgs.append(msg)
        self.seq.append(t[0])
        self.wall.append(t[1])
        self.sim_us.append(t[2])

    def parts(self):
        """(sub-group, has simulator time) for the rows with and without a simulator time."""
        if all(us is not None for us in self.sim_us):
            yield self, True
            return
        for timed in (True, False):
            sub = _Group()
            for i, us in enumerate(self.sim_us):
                if (us is not None) == timed:
                    sub.add(self.msgs[i], (self.seq[i], self.wall[i], us))
            if sub.msgs:
                yield sub, timed

    def index(self, timed: bool, rows=None) -> list:
        pick = (lambda v: v) if rows is None else (lambda v: [v[i] for i in rows])
        return time_columns(pick(self.seq), pick(self.wall), pick(self.sim_us) if timed else None)


# ---------------------------------------------------------------------- the file
def _optimize(inputs: list[Path], out: Path) -> subprocess.Popen:
    """``rerun rrd optimize`` of ``inputs`` into ``out`` (compacted chunks), niced, started."""
    cmd = [rerun_binary(), "rrd", "optimize", "--num-pass", str(COMPACT_PASSES)]
    cmd += ["--continue-on-error", *map(str, inputs), "-o", str(out)]
    return subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: os.nice(10),
    )


def merge_segments(
    seg_dir: Path, path: Path, end: str, recording_id: str | None = None, gaps=()
) -> int:
    """Merge (and compact) the segments in ``seg_dir`` into ``path`` atomically, remove them.

    ``end`` goes into ``static/recording`` (``closed``, ``recorder_stop``, ``recovered``...)
    with the default blueprint, in a last small segment, and the ``gaps`` (s) a restarted
    recorder left (:meth:`Recorder.start`). A segment without its footer (the one open at a
    kill -9) is read up to its last flush. Returns the segments merged.
    """
    if recording_id is None:
        id_file = seg_dir / "recording_id"
        recording_id = id_file.read_text().strip() if id_file.exists() else str(uuid.uuid4())
    segments = sorted(p for p in seg_dir.glob("*.rrd") if p.stat().st_size > 0)
    marker_path = seg_dir / "zz-end.rrd"
    marker = rr.RecordingStream(APP_ID, recording_id=recording_id)
    try:
        marker.set_sinks(rr.FileSink(str(marker_path)), default_blueprint=default_blueprint())
    except RuntimeError as exc:
        raise RecorderWriteError(f"cannot write {marker_path}: {exc}") from None
    marker.send_recording_name(path.stem)
    values = {"end": end, "segments": len(segments), "gaps": len(gaps), "gap_s": float(sum(gaps))}
    marker.log("static/recording", rr.AnyValues(**_prefixed("recording", values)), static=True)
    marker.flush()
    marker.disconnect()
    tmp = path.with_name(path.name + ".tmp")
    job = _optimize([*segments, marker_path], tmp)
    _, err = job.communicate()
    if job.returncode != 0 or not tmp.exists() or tmp.stat().st_size == 0:
        raise RecorderWriteError(f"cannot write {path}: {err.decode(errors='replace')[-300:]}")
    os.replace(tmp, path)
    shutil.rmtree(seg_dir, ignore_errors=True)
    return len(segments)


def recover_segments(out_dir: Path, keep: Path | None = None) -> list[Path]:
    """Merge segment folders left by a recorder that died (not held by a live one, not
    ``keep``: the one a restarted recorder continues); files."""
    recovered = []
    for seg_dir in sorted(out_dir.glob("*" + SEGMENTS_SUFFIX)):
        if seg_dir == keep:
            continue
        lock_path = seg_dir / "lock"
        try:
            lock = open(lock_path, "a")  # noqa: SIM115 (closed below)
        except OSError:
            continue
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # a live recorder writes there
            lock.close()
            continue
        path = seg_dir.with_name(seg_dir.name.removesuffix(SEGMENTS_SUFFIX))
        try:
            merge_segments(seg_dir, path, "recovered")
            recovered.append(path)
        finally:
            lock.close()
    return recovered


WRITTEN = "written"  # in a segment folder: "<wall s> <msg_seq>" of the last message flushed
RESUME_WITHIN_S = 120.0  # s: a flight folder written this recently, its recorder dead, is
# continued (a restart under load can take tens of seconds); older ones are recovered as cut


def resumable(out_dir: Path, now_wall: float) -> Path | None:
    """The segment folder a restarted recorder continues: a flight's (not an idle file's),
    not held by a live recorder, last written within :data:`RESUME_WITHIN_S` (its recorder
    died in flight: killed, restarted by ``up``); None when there is none."""
    best = None
    for seg_dir in out_dir.glob("*" + SEGMENTS_SUFFIX):
        if seg_dir.name.endswith("-idle.rrd" + SEGMENTS_SUFFIX):
            continue
        try:
            with open(seg_dir / "lock", "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # (released at close)
            written = last_written(seg_dir)[0]
        except OSError:  # a live recorder writes there, or it is gone
            continue
        if now_wall - written <= RESUME_WITHIN_S and (best is None or written > best[0]):
            best = (written, seg_dir)
    return None if best is None else best[1]


def last_written(seg_dir: Path) -> tuple[float, int]:
    """(wall time s, ``msg_seq``) of the last message flushed into ``seg_dir`` (its newest
    file's time and seq 0 when the folder does not say)."""
    try:
        wall, seq = (seg_dir / WRITTEN).read_text().split()
        return float(wall), int(seq)
    except (OSError, ValueError):
        return max(p.stat().st_mtime for p in seg_dir.iterdir()), 0


class SegmentedFile:
    """One .rrd written as segments (``segment_s`` each), compacted in the background every
    ``compact_segments`` closed segments (``rerun rrd optimize``: small per-batch chunks make
    large files), merged into the file when it closes. ``resume``: continue the folder a
    dead recorder left (``rec`` has its recording id), after its last segment."""

    def __init__(
        self, path: Path, rec: rr.RecordingStream, segment_s: float, compact: int, resume=False
    ):
        self.path = path
        self.dir = segment_dir(path)
        self.rec = rec
        self.segment_s = segment_s
        self.compact_segments = compact
        self.gaps: list[float] = []  # s, a restarted recorder's (merge_segments)
        try:
            self.dir.mkdir(parents=True, exist_ok=resume)
            self._lock = open(self.dir / "lock", "a")  # noqa: SIM115 (closed in close)
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if not resume:
                (self.dir / "recording_id").write_text(str(rec.get_recording_id()))
        except OSError as exc:
            raise RecorderWriteError(f"cannot write {self.dir}: {exc}") from None
        done = [int(p.stem) for p in self.dir.glob("*.rrd") if p.stem.isdigit()]
        self.index = max(done, default=-1) + 1
        self._compacted = self.index  # segments before this index: compacted, or a dead
        # recorder's (the final merge takes them as they are)
        self._job: tuple[subprocess.Popen, list[Path], Path] | None = None
        self._sink()

    def _segment(self, i: int) -> Path:
        return self.dir / f"{i:06d}.rrd"

    def _sink(self) -> None:
        self.opened = time.monotonic()
        try:
            self.rec.set_sinks(rr.FileSink(str(self._segment(self.index))))
        except RuntimeError as exc:
            raise RecorderWriteError(f"cannot write {self._segment(self.index)}: {exc}") from None

    def tick(self, last: tuple[float, int] | None = None) -> None:
        """Flush what was sent (``last``: its last message's (wall s, msg_seq), noted for a
        restarted recorder); start the next segment when this one is ``segment_s`` old;
        start or finish a background compaction."""
        self._compaction()
        if time.monotonic() - self.opened < self.segment_s:
            self.rec.flush(timeout_sec=5.0)
            self._note(last)
            return
        self.index += 1
        self._sink()  # closes the previous segment with its footer
        done = self._segment(self.index - 1)
        if not done.exists() or done.stat().st_size == 0:
            raise RecorderWriteError(f"segment {done} was not written")
        self._note(last)

    def _note(self, last: tuple[float, int] | None) -> None:
        if last is None:
            return
        tmp = self.dir / (WRITTEN + ".tmp")
        try:
            tmp.write_text(f"{last[0]!r} {last[1]}")
            os.replace(tmp, self.dir / WRITTEN)
        except OSError as exc:
            raise RecorderWriteError(f"cannot write {tmp}: {exc}") from None

    def _compaction(self, wait: bool = False) -> None:
        if self._job is not None:
            job, inputs, out = self._job
            if wait:
                job.wait()
            if job.poll() is None:
                return
            self._job = None
            tmp = out.with_name(out.name + ".tmp")
            if job.returncode == 0 and tmp.exists() and tmp.stat().st_size > 0:
                os.replace(tmp, out)
                for p in inputs:
                    p.unlink(missing_ok=True)
            else:  # the segments stay; the final merge takes them as they are
                LOG.warning(
                    "compaction of %s failed: %s",
                    inputs[0].parent,
                    cast(IO[bytes], job.stderr).read(),
                )
                tmp.unlink(missing_ok=True)
        if not wait and self.index - self._compacted >= self.compact_segments:
            inputs = [self._segment(i) for i in range(self._compacted, self.index)]
            inputs = [p for p in inputs if p.exists() and p.stat().st_size > 0]
            out = self.dir / f"c{self._compacted:06d}.rrd"
            self._compacted = self.index
            if inputs:
                self._job = (_optimize(inputs, out.with_name(out.name + ".tmp")), inputs, out)

    def close(self, end: str) -> Path:
        self.rec.flush(timeout_sec=5.0)
        self.rec.disconnect()
        self._compaction(wait=True)
        try:
            rid = str(self.rec.get_recording_id())
            merge_segments(self.dir, self.path, end, rid, self.gaps)
        except OSError as exc:
            raise RecorderWriteError(f"cannot write {self.path}: {exc}") from None
        finally:
            self._lock.close()
        return self.path


# ---------------------------------------------------------------------------- the log
class FlightLog:
    """One Rerun recording (file and/or viewer) and the mapping of messages onto entities.

    :meth:`log` adds a message's rows to the current batch; :meth:`flush` sends the batch.
    """

    def __init__(
        self,
        path: Path | None,
        connect_url: str | None,
        static: dict,
        cfg,
        segment_s=None,
        resume_id: str | None = None,
        seq_base: int = 0,
    ):
        """``resume_id``: continue ``path``'s segment folder, whose recording this is;
        ``seq_base``: added to every ``msg_seq`` (a resumed file's numbering goes on)."""
        self.path = path
        self.cfg = cfg
        self.vehicle: VehicleParams = static["vehicle"]
        self.bounds: StateBounds = static["bounds"]
        recording_id = resume_id or str(uuid.uuid4())
        self.streams: list[rr.RecordingStream] = []
        self.file: SegmentedFile | None = None
        self._last: tuple[float, int] | None = None  # (wall s, msg_seq) of the last message
        self._seq_base = seq_base
        if path is not None:
            rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
            segment_s = segment_s or cfg.segment_s
            resume = resume_id is not None
            self.file = SegmentedFile(path, rec, segment_s, cfg.compact_segments, resume)
            self.streams.append(rec)
        if connect_url:
            viewer = rr.RecordingStream(APP_ID, recording_id=recording_id)
            viewer.set_sinks(rr.GrpcSink(connect_url), default_blueprint=default_blueprint())
            if path is not None:
                viewer.send_recording_name(path.stem)
            self.streams.append(viewer)
        self._groups: dict[str, _Group] = {}  # this batch's messages per raw entity
        self._texts: list = []  # this batch's text log lines: (t, text, level)
        self._extra: list = []  # (entity, t, archetype) rows outside the views (mission path)
        self._trail: deque = deque(maxlen=cfg.trail_points)
        # (first, last) (seq, wall, sim_us) of the states in the file
        self._state_span: tuple[Any, ...] | None = None
        # the last simulator time heard (sim_time of untimed messages)
        self._sim_us: int | None = None
        self._mode = self._sim_status = self._controller = None
        self._mission_count = 0
        self._mission: dict[int, np.ndarray] = {}
        self._log_static(static)

    def _static(self, entity: str, archetype) -> None:
        for rec in self.streams:
            rec.log(entity, archetype, static=True)

    def _log_static(self, static: dict) -> None:
        v, b = self.vehicle, self.bounds
        self._static("static/vehicle", rr.AnyValues(**_prefixed("vehicle", dataclasses.asdict(v))))
        self._static("static/bounds", rr.AnyValues(**_prefixed("bounds", dataclasses.asdict(b))))
        for name, text in static["config_files"].items():
            self._static(f"static/config/{name}", rr.TextDocument(text))
        self._static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        half = (v.arm_length, v.arm_length, self.cfg.quad_box_height_m / 2)
        for i, color in ((1, (60, 120, 230)), (2, (230, 140, 40))):
            self._static(
                f"world/quad{i}/body",
                rr.Boxes3D(half_sizes=[half], colors=[color], fill_mode="solid"),
            )
        self._static(
            "world/payload",
            rr.Points3D.from_fields(radii=[0.04], colors=[(240, 240, 240)]),
        )
        self._static("world/payload_trail", rr.LineStrips3D.from_fields(radii=[0.005]))
        for i in (1, 2):
            self._static(f"world/cable{i}", rr.LineStrips3D.from_fields(radii=[0.006]))
        self._static(
            "world/reference_point", rr.Points3D.from_fields(radii=[0.03], colors=[(255, 0, 255)])
        )
        self._static(
            "world/prediction",
            rr.LineStrips3D.from_fields(radii=[0.008], colors=[(255, 220, 0)]),
        )
        rotors = [f"q{q} rotor {r}" for q in (1, 2) for r in range(1, 5)]
        for q in (1, 2):
            self._static(f"plots/rotors/quad{q}", rr.SeriesLines(names=rotors[4 * q - 4 : 4 * q]))
        limits = rr.SeriesLines(names=["min", "max"], colors=[(200, 0, 0), (200, 0, 0)])
        for path in ("plots/rotors/quad1_limits", "plots/rotors/quad2_limits"):
            self._static(path, limits)
        self._static("plots/alpha/bounds", limits)
        self._static("plots/beta/bounds", rr.SeriesLines(names=["-max", "-min", "min", "max"]))
        self._static("plots/alpha/cables", rr.SeriesLines(names=["alpha 1", "alpha 2"]))
        self._static("plots/beta/cables", rr.SeriesLines(names=["beta 1", "beta 2"]))
        self._static("plots/tension", rr.SeriesLines(names=["cable 1", "cable 2"]))
        for q in (1, 2):
            self._static(f"plots/euler/quad{q}", rr.SeriesLines(names=["phi", "theta", "psi"]))
        self._static("plots/payload/x/bound", rr.SeriesLines(names=["x min"], colors=[(200, 0, 0)]))

    # -------------------------------------------------------------- per message
    def log(self, msg, seq: int, wall_s: float) -> None:
        """Add one message to the batch (sent by :meth:`flush`)."""
        name = msg.get_type()
        if hasattr(msg, "time_usec") and name != "HEARTBEAT":
            self._sim_us = int(msg.time_usec)
        seq += self._seq_base
        t = (seq, wall_s, self._sim_us)
        self._last = (wall_s, seq)
        entity = raw_entity(msg.get_srcSystem(), msg.get_srcComponent(), name)
        group = self._groups.get(entity)
        if group is None:
            group = self._groups[entity] = _Group()
        group.add(msg, t)
        if name == "TANDEM_SIM_STATE" and msg.sim_status != self._sim_status:
            self._sim_status = msg.sim_status
            status = name_of(SimStatus, msg.sim_status)
            self._text(f"sim status {status}", 6, "rec", t)
        elif name == "TANDEM_CONTROLLER_STATUS" and (
            msg.mode != self._mode or msg.controller != self._controller
        ):
            self._mode, self._controller = msg.mode, msg.controller
            ctrl = CONTROLLER_NAMES.get(msg.controller, msg.controller)
            self._text(f"mode {name_of(Mode, msg.mode)}, controller {ctrl}", 6, "fc", t)
        elif name == "MISSION_COUNT":
            self._mission_count, self._mission = msg.count, {}
        elif name == "MISSION_ITEM_INT":
            self._mission_item(msg, t)

    def text(self, text: str, severity: int, who: str, seq: int, wall_s: float) -> None:
        """A line in the text log at the message (seq, wall_s) that carried it."""
        self._text(text, severity, who, (seq + self._seq_base, wall_s, self._sim_us))

    def _text(self, text: str, severity: int, who: str, t: tuple) -> None:
        self._texts.append((t, f"[{who}] {text}", SEVERITY_LEVELS.get(severity, "INFO")))

    def _send(self, entity: str, index: list, columns) -> None:
        for rec in self.streams:
            rec.send_columns(entity, indexes=index, columns=columns)

    def _state_views(self, g: _Group, cols: dict, index: list) -> None:
        """3D scene and plots of a batch's simulator states (``cols``: their wire columns,
        :func:`messages.columns.wire_columns`), one row per state."""
        send, v, n = self._send, self.vehicle, len(g.msgs)
        p = cols["payload_pos"].astype(np.float64)
        quad_pos = cols["quad_pos"].astype(np.float64).reshape(n, 2, 3)
        quad_q = cols["quad_q"].astype(np.float64).reshape(n, 2, 4)
        rotor = cols["rotor_speed"].astype(np.float64)
        tension = cols["cable_tension"].astype(np.float64)
        taut = cols["cable_taut"].astype(np.int64)
        self._trail.extend(p)
        send("world/payload", index, rr.Points3D.columns(positions=p))
        thrust = v.thrust_coefficient * np.sum(rotor.reshape(n, 2, 4) ** 2, axis=2)
        for i in range(2):
            send(
                f"world/quad{i + 1}",
                index,
                rr.Transform3D.columns(
                    translation=quad_pos[:, i], quaternion=quad_q[:, i][:, [1, 2, 3, 0]]
                ),
            )
            arrows = np.zeros((n, 3))
            arrows[:, 2] = thrust[:, i] * self.cfg.thrust_arrow_m_per_n
            send(f"world/quad{i + 1}/thrust", index, rr.Arrows3D.columns(vectors=arrows))
            colors = np.where(((taut >> i) & 1)[:, None] == 1, TAUT_COLOR, SLACK_COLOR)
            send(
                f"world/cable{i + 1}",
                index,
                rr.LineStrips3D.columns(
                    strips=np.stack([quad_pos[:, i], p], axis=1),  # (n, 2, 3): one conversion
                    colors=colors.astype(np.uint8),
                    labels=[f"{x:.2f} N" for x in tension[:, i]],
                ),
            )
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/actual", index, rr.Scalars.columns(scalars=p[:, j]))
        for q in (1, 2):
            rotors = rr.Scalars.columns(scalars=rotor[:, 4 * q - 4 : 4 * q])
            send(f"plots/rotors/quad{q}", index, rotors)
        alpha, beta = cable_angles(quad_pos, p)
        send("plots/alpha/cables", index, rr.Scalars.columns(scalars=np.degrees(alpha)))
        send("plots/beta/cables", index, rr.Scalars.columns(scalars=np.degrees(beta)))
        euler = np.degrees(euler_zyx(quad_q))
        for q in (1, 2):
            send(f"plots/euler/quad{q}", index, rr.Scalars.columns(scalars=euler[:, q - 1]))
        send("plots/tension", index, rr.Scalars.columns(scalars=tension))
        first = (g.seq[0], g.wall[0], g.sim_us[0])
        self._state_span = (self._state_span or (first,))[:1] + (
            (g.seq[-1], g.wall[-1], g.sim_us[-1]),
        )
        send(
            "world/payload_trail",
            g.index(True, [n - 1]),
            rr.LineStrips3D.columns(strips=[np.asarray(self._trail)]),
        )

    def _bound_lines(self) -> None:
        """The constant bound lines, drawn from the file's first to its last state (at close)."""
        if self._state_span is None:
            return
        v, b = self.vehicle, self.bounds
        first, last = self._state_span
        edge = time_columns([first[0], last[0]], [first[1], last[1]], [first[2], last[2]])
        lo, hi = b.beta_abs_min_deg, b.beta_abs_max_deg
        for entity, values in (
            ("plots/rotors/quad1_limits", (v.rotor_speed_min, v.rotor_speed_max)),
            ("plots/rotors/quad2_limits", (v.rotor_speed_min, v.rotor_speed_max)),
            ("plots/payload/x/bound", (b.payload_x_min_m,)),
            ("plots/alpha/bounds", (b.alpha_min_deg, b.alpha_max_deg)),
            ("plots/beta/bounds", (-hi, -lo, lo, hi)),
        ):
            self._send(entity, edge, rr.Scalars.columns(scalars=np.tile(values, (2, 1))))

    def _estimate_views(self, cols: dict, index: list) -> None:
        """The fc's estimate (TANDEM_ESTIMATE) beside the truth's plots (``.../estimate``) and
        the estimator's own tab: standard deviations, innovation ratio, flags, gyro biases."""
        send = self._send
        x = cols["x"].astype(np.float64)  # (n, 26), the paper's order
        std = cols["std"].astype(np.float64)
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/estimate", index, rr.Scalars.columns(scalars=x[:, 2 * j]))
        send("plots/alpha/estimate", index, rr.Scalars.columns(scalars=np.degrees(x[:, [6, 16]])))
        send("plots/beta/estimate", index, rr.Scalars.columns(scalars=np.degrees(x[:, [8, 18]])))
        for q, first in ((1, 10), (2, 20)):
            euler = np.degrees(x[:, [first, first + 2, first + 4]])
            send(f"plots/euler/quad{q}/estimate", index, rr.Scalars.columns(scalars=euler))
        for entity, values in (
            ("payload_std_mm", std[:, [0, 2, 4]] * 1e3),
            ("cable_std_deg", np.degrees(std[:, [6, 8, 16, 18]])),
            ("innovation_ratio", cols["innovation_ratio"].astype(np.float64)),
            ("flags", cols["flags"].astype(np.float64)),
            ("gyro_bias_deg_s", np.degrees(cols["gyro_bias"].astype(np.float64))),
        ):
            send(f"plots/estimator/{entity}", index, rr.Scalars.columns(scalars=values))

    def _status_views(self, cols: dict, index: list) -> None:
        """Reference, prediction and solver plots of a batch's controller statuses (``cols``:
        their wire columns)."""
        send = self._send
        ref = cols["ref_pos"].astype(np.float64)
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/reference", index, rr.Scalars.columns(scalars=ref[:, j]))
        send("world/reference_point", index, rr.Points3D.columns(positions=ref))
        path = np.stack([cols["pred_x"], cols["pred_y"], cols["pred_z"]], axis=2)  # (n, K, 3)
        points = np.minimum(cols["horizon_len"].astype(np.int64) + 1, path.shape[1])
        if (points == points[0]).all():
            preds: Any = path[:, : points[0]].astype(np.float64)  # (n, N + 1, 3): one conversion
        else:
            preds = [x[:k].astype(np.float64) for x, k in zip(path, points, strict=True)]
        send("world/prediction", index, rr.LineStrips3D.columns(strips=preds))
        qp_status = cols["qp_status"]
        solve_ms = np.where(
            qp_status != QpStatus.NOT_RUN,
            cols["solve_time"].astype(np.float64) * 1e3,
            np.nan,
        )
        for entity, values in (
            ("solve_time_ms", solve_ms),
            ("iterations", cols["iterations"]),
            ("qp_status", qp_status),
            ("max_slack", cols["max_slack"]),
            ("missed_deadlines", cols["missed_deadlines"]),
            ("latency_ms", cols["latency"].astype(np.float64) * 1e3),
        ):
            send(
                f"plots/solver/{entity}",
                index,
                rr.Scalars.columns(scalars=np.asarray(values, float)),
            )

    def _mission_item(self, msg, t) -> None:
        try:
            _, pos, _ = decode_waypoint(msg)
        except ValueError:
            return
        self._mission[msg.seq] = pos
        if self._mission_count and len(self._mission) == self._mission_count:
            path = np.asarray([self._mission[i] for i in sorted(self._mission)])
            strips = rr.LineStrips3D(path[None], colors=[(255, 0, 255)], radii=0.004)
            self._extra.append(("world/reference", t, strips))

    def plant(self, msg) -> None:
        """``static/plant``: the vehicle the simulator integrates (its TANDEM_PLANT fields)."""
        values = {k: v for k, v in _raw_values(msg).items() if k != "time_usec"}
        self._static("static/plant", rr.AnyValues(**_prefixed("plant", values)))

    def announce(self, flight: dict, seq: int) -> None:
        entity = rr.AnyValues(**_prefixed("flight", {**flight, "announced_seq": seq}))
        self._static("static/flight", entity)

    def flush(self) -> None:
        """Send the batch (one ``send_columns`` per entity) and flush the file."""
        for entity, group in self._groups.items():
            name = entity.rsplit("/", 1)[-1]
            for part, timed in group.parts():
                index = part.index(timed)
                cols = wire_columns(part.msgs)
                self._send(entity, index, raw_columns(name, cols))
                if name == "TANDEM_SIM_STATE" and timed:
                    self._state_views(part, cols, index)
                elif name == "TANDEM_CONTROLLER_STATUS" and timed:
                    self._status_views(cols, index)
                elif name == "TANDEM_ESTIMATE" and timed:
                    self._estimate_views(cols, index)
        self._groups = {}
        if self._texts:
            times, text, level = zip(*self._texts, strict=True)
            g = _Group(seq=[t[0] for t in times], wall=[t[1] for t in times])
            g.sim_us = [t[2] for t in times]
            timed = all(us is not None for us in g.sim_us)
            self._send(
                "log", g.index(timed), rr.TextLog.columns(text=list(text), level=list(level))
            )
            self._texts = []
        for entity, t, archetype in self._extra:
            for rec in self.streams:
                rec.set_time("msg_seq", sequence=t[0])
                rec.set_time("wall_time", timestamp=t[1])
                if t[2] is not None:
                    rec.set_time("sim_time", duration=np.timedelta64(t[2], "us"))
                rec.log(entity, archetype)
        self._extra = []
        if self.file is not None:
            self.file.tick(self._last)

    def gap(self, from_wall: float, to_wall: float, seq: int) -> None:
        """A restarted recorder's gap: nothing heard from ``from_wall`` to ``to_wall`` (s)."""
        gap = max(0.0, to_wall - from_wall)
        if self.file is not None:
            self.file.gaps.append(gap)
        self.text(f"recorder restarted: {gap:.2f} s not recorded", 4, "rec", seq, to_wall)

    def close(self, end: str) -> Path | None:
        """Send what is left and close; the merged file (None without a file). The file first:
        the live viewer is best effort (under ``up --viewer`` it stops with the recorder), a
        flush it cannot take is logged and never costs the file."""
        self._bound_lines()
        self.flush()
        path = self.file.close(end) if self.file is not None else None
        for rec in self.streams[1 if self.file else 0 :]:
            try:
                rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
            except RuntimeError as exc:  # Rerun: "Flush timed out - not all log messages were sent"
                LOG.warning("live viewer: %s", exc)
            rec.disconnect()
        return path


# --------------------------------------------------------------------------- the node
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
        if self._log is None:
            return
        log, self._log = self._log, None
        path = log.close(end)
        self._flight_state = None
        if path is not None:
            self.files.append(path)
            LOG.info("recorded %s", path)
            self.publish_text(mav.MAV_SEVERITY_INFO, recorded_text(self.shown(path)))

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
        while not self._stop.wait(self.cfg.batch_s):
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


RUN_AS_ENV = "TANDEM_RECORDER_USER"  # "uid:gid": started as root, own the folder, run as them
HOST_DIR_ENV = "TANDEM_RECORDINGS_HOST_DIR"  # the output folder's path on the host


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
    from ground import ports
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
    time.sleep(0.1)
    bus.close()
    if recorder.error is not None:
        print(f"tandem-gcs record: write error: {recorder.error}", file=sys.stderr, flush=True)
        return EXIT_WRITE_ERROR
    return EXIT_OK if recorder.count_in == recorder.count_logged else EXIT_NOT_ALL_LOGGED
