"""Two recorders on one folder (a fresh-stack campaign: every case's recorder writes to the
campaign's recordings/): a new file's segment folder appears with its lock already held, so
another recorder starting meanwhile (which recovers dead recorders' folders and looks for one
to resume) neither takes it nor makes its owner fail ("Resource temporarily unavailable")."""

from __future__ import annotations

import multiprocessing
import time
from pathlib import Path

import rerun as rr

from recorder.segments import RecorderWriteError, SegmentedFile, recover_segments, resumable

FILES = 120


def _other_recorder_starting(out_dir: str, stop) -> None:
    """What a recorder starting beside the test's does with the folder, over and over."""
    while not stop.is_set():
        resumable(Path(out_dir), time.time())
        recover_segments(Path(out_dir))


def test_a_new_files_folder_is_never_another_recorders(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    others = [
        ctx.Process(target=_other_recorder_starting, args=(str(tmp_path), stop)) for _ in range(2)
    ]
    for other in others:
        other.start()
    failed, taken = [], []
    try:
        time.sleep(1.0)  # (its interpreter up and looping)
        for i in range(FILES):
            path = tmp_path / f"f{i:03d}.rrd"
            rec = rr.RecordingStream("tandem-test", recording_id=f"lock-{i}")
            try:
                f = SegmentedFile(path, rec, segment_s=10.0, compact=100)
            except RecorderWriteError as exc:
                failed.append(str(exc))
                continue
            if path.exists() or not f.dir.is_dir():  # merged away as a dead recorder's
                taken.append(path.name)
            f.close("closed")
    finally:
        stop.set()
        for other in others:
            other.join(timeout=10)
    assert not failed, f"{len(failed)} of {FILES} files could not start: {failed[:3]}"
    assert not taken, f"{len(taken)} of {FILES} live folders were recovered: {taken[:3]}"
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) == [f"f{i:03d}.rrd" for i in range(FILES)]
