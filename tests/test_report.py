"""``report`` on a demo recording reproduces the demo's ``fly --json`` summary; the recorder
counts every message in and logged (issue 6 acceptance 3 and 5). Real processes, private ports.
"""

from __future__ import annotations

import json
import re
import struct
import subprocess
from pathlib import Path

import numpy as np
from matplotlib.image import imread

from ground.report import FIG_DPI, FIG_SIZE_IN, FIGURES
from ground.rrd_reader import read_recording
from ground.summary import clean_summary, summary_table
from tests.sil import BIN, ROOT

SKIP = {"wall_s", "recording"}  # wall clock and file name are not flight numbers


def gcs(cfg: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "tandem-gcs"), *args, "--config", str(cfg)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def assert_same(live, replay, where=""):
    if isinstance(live, dict):
        assert set(live) == set(replay), where
        for k in live:
            if k not in SKIP:
                assert_same(live[k], replay[k], f"{where}.{k}")
    elif isinstance(live, float) and isinstance(replay, float):
        assert abs(live - replay) <= 1e-6, (where, live, replay)
    else:
        assert live == replay, (where, live, replay)


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


def test_report_reproduces_the_demo_summary_and_writes_every_figure(demo_flight, tmp_path):
    """On the recording of the demo flight (tests/conftest.py: flown once, read also by the
    demo test of tests/test_sil_stack.py); the figures go to this test's own tmp_path."""
    demo, cfg = demo_flight.result, demo_flight.cfg
    assert demo.returncode == 0, demo.stderr
    live = json.loads(demo.stdout)
    assert live["result"] == "completed" and live["ticks"] == 150
    path = Path(live["recording"])
    assert path.is_file() and path.name.endswith("-spiral-mpc.rrd")

    report = gcs(cfg, tmp_path, "report", str(path), "--json", "--out", str(tmp_path / "fig"))
    assert report.returncode == 0, report.stderr
    replay = json.loads(report.stdout)
    assert_same(live, replay)
    assert replay["recording"] == str(path)
    # for a person: the table fly prints, row for row (the wall time is the recording's)
    table = gcs(cfg, tmp_path, "report", str(path), "--out", str(tmp_path / "fig"))
    assert table.returncode == 0, table.stderr
    assert "{" not in table.stdout, table.stdout  # no Python dicts in the table
    for row in summary_table(clean_summary(live)).splitlines():
        if not row.startswith("ticks / sim / wall"):
            assert row in table.stdout.splitlines(), (row, table.stdout)

    expected = (round(FIG_SIZE_IN[0] * FIG_DPI), round(FIG_SIZE_IN[1] * FIG_DPI))
    for name in FIGURES:
        png = tmp_path / "fig" / f"{name}.png"
        assert png_size(png) == expected, name
        pixels = imread(png)[..., :3].reshape(-1, 3)
        assert np.unique(pixels, axis=0).shape[0] > 50, f"{name} looks blank"
        assert (pixels.min(axis=1) < 0.5).mean() > 0.005, f"{name} has almost no ink"

    # acceptance 5: the recorder reports count in = count logged, and the file holds them all
    log = (demo_flight.dir / "logs" / "recorder.log").read_text()
    m = re.search(r"recorder: (\d+) in, (\d+) logged, (?:\d+ dropped, )?files (.*)", log)
    assert m, log
    assert m.group(1) == m.group(2)
    # the flight's file, then (when the stack outlived the file's tail: a loaded machine) the
    # idle file of what was heard after it; together they hold every message logged
    files = [Path(f) for f in m.group(3).strip().split(", ")]
    assert files[0].name == path.name and all(f.name.endswith("-idle.rrd") for f in files[1:]), files
    assert sum(read_recording(f).message_count() for f in files) == int(m.group(2))


def test_report_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    result = gcs(ROOT / "config", tmp_path, "report", str(bad))
    assert result.returncode == 2 and "error" in result.stderr
