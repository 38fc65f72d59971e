"""CSV of timed payload waypoints for ``tandem-gcs fly csv FILE``.

Format: a header row naming the columns ``t,x,y,z`` (any order, extra columns rejected),
then one row per waypoint: t in seconds from the start (the first 0 or more, strictly
increasing), x, y, z in metres, world frame z up. Blank lines and lines starting with #
are skipped. Every error names the file and the line.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from ground.trajectories import Waypoints

COLUMNS = ("t", "x", "y", "z")


class CsvError(ValueError):
    """A malformed waypoint file; the message names the file and line."""


def load_waypoints_csv(path: str | Path) -> Waypoints:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CsvError(f"{path}: cannot read: {exc.strerror}") from None
    rows = [
        (n, row)
        for n, row in enumerate(csv.reader(text.splitlines()), start=1)
        if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
    ]
    if not rows:
        raise CsvError(f"{path}: empty file (expected a header t,x,y,z)")
    header_line, header = rows[0]
    names = [h.strip().lower() for h in header]
    if sorted(names) != sorted(COLUMNS):
        raise CsvError(f"{path}:{header_line}: header must name the columns t,x,y,z, got {header}")
    order = [names.index(c) for c in COLUMNS]
    times, points = [], []
    for line, row in rows[1:]:
        if len(row) != len(COLUMNS):
            raise CsvError(f"{path}:{line}: expected 4 values, got {len(row)}")
        try:
            values = [float(row[i]) for i in order]
        except ValueError:
            raise CsvError(f"{path}:{line}: not a number in {row}") from None
        if not all(math.isfinite(v) for v in values):
            raise CsvError(f"{path}:{line}: values must be finite, got {row}")
        t = values[0]
        if not times and t < 0:
            raise CsvError(f"{path}:{line}: the first time must be >= 0, got {t}")
        if times and t <= times[-1]:
            raise CsvError(f"{path}:{line}: time {t} does not increase (previous {times[-1]})")
        times.append(t)
        points.append(tuple(values[1:]))
    if len(times) < 2:
        raise CsvError(f"{path}: needs at least two waypoints, got {len(times)}")
    t0 = times[0]
    return Waypoints(tuple(t - t0 for t in times), tuple(points))
