"""The campaign's results table: one row per case, ``results.parquet`` (pyarrow) and
``results.csv`` in the output directory, rewritten after every finished case (write to a
temporary file, then rename), so an interrupted campaign keeps every row it finished.

Columns: ``case_id``, ``campaign``, ``index``, one ``axis.<key>`` per axis (arrays as JSON
text), the flight summary flattened (nested keys joined with '_', e.g. ``solve_ms_p50``),
``result`` ("completed", "diverged", ... from the flight; "error" when the case could not
fly), ``reason``, ``recording``, ``stack_up_s`` / ``stack_stop_s`` (wall s from the nodes'
start to every heartbeat / to stop them), ``case_wall_s``, ``started_utc``, ``host``,
``seed``, ``fly_args`` (JSON: the ``tandem-gcs fly`` arguments), ``case_json`` (the case
spec) and ``config_json`` (every config file the case ran, ``{name: text}``).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ground.flight_result import Result

PARQUET, CSV = "results.parquet", "results.csv"
RETRIED_RESULTS = (Result.ERROR,)  # rows a resumed campaign flies again
FIRST_COLUMNS = ("case_id", "campaign", "index")


class ResultsTable:
    """Rows keyed by case id, in case order; ``save()`` writes Parquet and CSV."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self.rows: dict[str, dict] = {}
        path = out_dir / PARQUET
        if path.is_file():
            for row in pq.read_table(path).to_pylist():
                self.rows[row["case_id"]] = row

    def finished(self, case_id: str) -> bool:
        """True when the case has a row a resumed campaign keeps (not an error row)."""
        row = self.rows.get(case_id)
        return row is not None and row.get("result") not in RETRIED_RESULTS

    def put(self, row: dict) -> None:
        self.rows[row["case_id"]] = row

    def ordered(self) -> list[dict]:
        return sorted(self.rows.values(), key=lambda r: (r["campaign"], r["index"]))

    def columns(self) -> list[str]:
        names: dict[str, None] = dict.fromkeys(FIRST_COLUMNS)
        rows = self.ordered()
        for row in rows:
            names.update(dict.fromkeys(k for k in row if k.startswith("axis.")))
        for row in rows:
            names.update(dict.fromkeys(row))
        return list(names)

    def table(self) -> pa.Table:
        cols = self.columns()
        rows = self.ordered()
        arrays = {}
        for name in cols:
            values = [r.get(name) for r in rows]
            arrays[name] = _array(name, values)
        return pa.table(arrays)

    def save(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        table = self.table()
        tmp = self.out_dir / (PARQUET + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.out_dir / PARQUET)
        tmp = self.out_dir / (CSV + ".tmp")
        with tmp.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(table.column_names)
            for row in table.to_pylist():
                writer.writerow(["" if row[c] is None else row[c] for c in table.column_names])
        os.replace(tmp, self.out_dir / CSV)


def _array(name: str, values: list) -> pa.Array:
    """One column; numbers with ints and floats mixed become floats, mixed types text."""
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {int, float} and float in kinds:
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    if len(kinds) > 1:
        return pa.array([None if v is None else str(v) for v in values], pa.string())
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([None if v is None else str(v) for v in values], pa.string())
