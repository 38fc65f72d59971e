"""A recording as segments on disk: ``<file>.segments/`` of complete .rrd files, merged into
``<file>`` when it closes (``rerun rrd merge``/``optimize``), recovered after a kill -9,
resumed by a restarted recorder; file locks keep two recorders off one folder.

Segments of ``segment_s`` each (a complete .rrd with its footer once the next one starts).
After a kill -9 the closed segments verify and the open one is readable up to its last flush.
A recorder restarted in flight (``up`` restarts it) continues the flight's folder written in
the last :data:`RESUME_WITHIN_S` (same file, same recording): the flight stays one file, the
time no recorder ran is a warning in its log and counted in ``static/recording`` (``gaps``,
``gap_s``). Older folders are merged into ``<file>`` with ``end = "recovered"`` (a cut
recording). The folder's :data:`WRITTEN` note tells a restarted recorder where to go on.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import shutil
import subprocess
import time
import uuid
from pathlib import Path
from typing import IO, cast

import rerun as rr

from common.rerun_exe import rerun_binary
from recorder.blueprint import default_blueprint
from recorder.columns import (
    prefixed,
)

LOG = logging.getLogger("tandem.recorder")
SEGMENTS_SUFFIX = (
    ".segments"  # <file>.segments/: a file being written (ground/rrd_reader.py reads it too)
)
APP_ID = "tandem"
COMPACT_PASSES = 2  # rerun rrd optimize --num-pass: most of the gain, a fraction of the time
WRITTEN = "written"  # in a segment folder: "<wall s> <msg_seq>": the wall time of the last
# message flushed, the highest msg_seq that may be on disk (noted before a batch goes out)
RESUME_WITHIN_S = 120.0  # s: a flight folder written this recently, its recorder dead, is
# continued (a restart under load can take tens of seconds); older ones are recovered as cut


class RecorderWriteError(RuntimeError):
    """A recording file could not be written (the recorder stops: unhealthy, exit 4)."""


def segment_dir(path: Path) -> Path:
    """Where the segments of file ``path`` are written until it closes."""
    return path.with_name(path.name + SEGMENTS_SUFFIX)


def _optimize(inputs: list[Path], out: Path) -> subprocess.Popen:
    """``rerun rrd optimize`` of ``inputs`` into ``out`` (compacted chunks), started and niced
    (by its pid, once it runs: a ``preexec_fn`` between fork and exec deadlocked the child of
    this threaded process, and the merge waited for it forever)."""
    cmd = [rerun_binary(), "rrd", "optimize", "--num-pass", str(COMPACT_PASSES)]
    cmd += ["--continue-on-error", *map(str, inputs), "-o", str(out)]
    job = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    with contextlib.suppress(OSError):  # (it may have finished already)
        os.setpriority(os.PRIO_PROCESS, job.pid, os.getpriority(os.PRIO_PROCESS, 0) + 10)
    return job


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
    marker.log("static/recording", rr.AnyValues(**prefixed("recording", values)), static=True)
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
    """(wall time s of the last message flushed into ``seg_dir``, the highest ``msg_seq``
    that may be in it): a restarted recorder numbers its messages after that seq and counts
    its gap from that time (its newest file's time and seq 0 when the folder does not say)."""
    try:
        wall, seq = (seg_dir / WRITTEN).read_text().split()
        return float(wall), int(seq)
    except (OSError, ValueError):
        return max(p.stat().st_mtime for p in seg_dir.iterdir()), 0


def _locked(seg_dir: Path, create: bool):
    """``seg_dir``'s lock file, open and locked (``create``: the folder made first)."""
    if create:
        seg_dir.mkdir(parents=True)
    lock = open(seg_dir / "lock", "a")  # noqa: SIM115 (closed in SegmentedFile.close)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise
    return lock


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
        self._flushed_wall: float | None = None  # wall s of the last message flushed
        if resume:  # a dead recorder's (read before this recorder's lock touches the folder)
            try:
                self._flushed_wall = last_written(self.dir)[0]
            except (OSError, ValueError):  # no folder, or an empty one
                pass
        try:
            if resume:
                self.dir.mkdir(parents=True, exist_ok=True)
                self._lock = _locked(self.dir, create=False)
            else:  # made aside and locked, then moved in: no other recorder (starting, it
                # recovers dead recorders' folders) ever sees this one unlocked
                if self.dir.exists():
                    raise FileExistsError(f"{self.dir} exists")
                staging = self.dir.with_name(f".{self.dir.name}.{os.getpid()}.new")
                self._lock = _locked(staging, create=True)
                (staging / "recording_id").write_text(str(rec.get_recording_id()))
                os.rename(staging, self.dir)  # (the lock is the open file's: it stays held)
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

    def reserve(self, seq: int, first_wall: float) -> None:
        """Before a batch's rows go out: note its last ``msg_seq`` (rerun may write rows before
        the flush, and a kill -9 can come before :meth:`tick` notes them: a restarted
        recorder must number its messages after every row on disk), at the wall time of the
        last message flushed (of the batch's first, ``first_wall``, when none was)."""
        wall = first_wall if self._flushed_wall is None else self._flushed_wall
        self._write_note(wall, seq)

    def _note(self, last: tuple[float, int] | None) -> None:
        if last is None:
            return
        self._flushed_wall = last[0]
        self._write_note(*last)

    def _write_note(self, wall: float, seq: int) -> None:
        tmp = self.dir / (WRITTEN + ".tmp")
        try:
            tmp.write_text(f"{wall!r} {seq}")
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
