"""CSV of timed payload waypoints for ``tandem-gcs fly csv FILE``.

Format: a header row naming the columns ``t,x,y,z`` (any order, extra columns rejected),
then one row per waypoint: t in seconds from the start (the first 0 or more, strictly
increasing), x, y, z in metres, world frame z up. Blank lines and lines starting with #
are skipped; times beyond ``MAX_TIME_S`` (the longest mission) are refused. Every error names the file and the line. A file holds at most
``MAX_WAYPOINTS`` rows (a MAVLink mission's item count is a uint16) and must be UTF-8.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from ground.trajectories import Waypoints

COLUMNS = ("t", "x", "y", "z")
MAX_WAYPOINTS = 65535  # ground.checks.MISSION_ITEMS_MAX (MISSION_COUNT.count is a uint16)
WAYPOINT_SPACING_S = 0.1  # ground.flight.WAYPOINT_SPACING_S: the mission is sampled this often
MAX_TIME_S = 6553.0  # the longest mission that many items cover at that spacing (s)


class CsvError(ValueError):
    """A malformed waypoint file; the message names the file and line."""


def load_waypoints_csv(path: str | Path) -> Waypoints:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CsvError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise CsvError(
            f"{path}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
        ) from None
    rows = []
    reader = csv.reader(io.StringIO(text))
    n = 0
    while True:
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:  # e.g. a lone carriage return inside a field
            why = str(exc)
            if "new-line character" in why:
                why = "a line break (a lone \\r?) inside an unquoted field"
            raise CsvError(f"{path}:{reader.line_num}: malformed CSV: {why}") from None
        n += 1
        if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#"):
            rows.append((n, row))
            if len(rows) > MAX_WAYPOINTS + 1:  # (header + rows): stop reading, do not hold it all
                raise CsvError(
                    f"{path}:{n}: more than {MAX_WAYPOINTS} waypoints; a mission holds at most {MAX_WAYPOINTS}"
                )
    if not rows:
        raise CsvError(f"{path}: empty file (expected a header t,x,y,z)")
    header_line, header = rows[0]
    names = [h.strip().lower() for h in header]
    if sorted(names) != sorted(COLUMNS):
        raise CsvError(f"{path}:{header_line}: header must name the columns t,x,y,z, got {header}")
    order = [names.index(c) for c in COLUMNS]
    times: list[float] = []
    points: list[tuple[float, float, float]] = []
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
        if t > MAX_TIME_S:
            raise CsvError(
                f"{path}:{line}: time {t:g} s is beyond the longest mission ({MAX_TIME_S:g} s: "
                f"{MAX_WAYPOINTS} waypoints {WAYPOINT_SPACING_S:g} s apart)"
            )
        if not times and t < 0:
            raise CsvError(f"{path}:{line}: the first time must be >= 0, got {t}")
        if times and t <= times[-1]:
            raise CsvError(f"{path}:{line}: time {t} does not increase (previous {times[-1]})")
        times.append(t)
        points.append((values[1], values[2], values[3]))
    if len(times) < 2:
        raise CsvError(f"{path}: needs at least two waypoints, got {len(times)}")
    t0 = times[0]
    return Waypoints(tuple(t - t0 for t in times), tuple(points))
