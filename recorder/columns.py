"""The recorder's Arrow columns: each bus message raw under ``bus/<sysid>/<compid>/<NAME>``
(one row per message, ``msg_seq`` / ``sim_time`` / ``wall_time`` timelines), and a batch's
messages grouped per entity (:class:`MessageGroup`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import rerun as rr


def raw_entity(sysid: int, compid: int, name: str) -> str:
    """Entity path of the raw rows of message ``name`` from sender (sysid, compid)."""
    return f"bus/{sysid}/{compid}/{name}"


def raw_values(msg) -> dict:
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


def prefixed(prefix: str, values: dict) -> dict:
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


def list_rows(values, n: int, k: int = 1) -> pa.ListArray:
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
            columns[key] = list_rows(text, n)
        else:
            dtype = np.float64 if col.dtype.kind == "f" else np.int64
            columns[key] = list_rows(
                col.astype(dtype).ravel(), n, col.shape[1] if col.ndim > 1 else 1
            )
    return list(rr.AnyValues.columns(**columns))


@dataclass
class MessageGroup:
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
            sub = MessageGroup()
            for i, us in enumerate(self.sim_us):
                if (us is not None) == timed:
                    sub.add(self.msgs[i], (self.seq[i], self.wall[i], us))
            if sub.msgs:
                yield sub, timed

    def index(self, timed: bool, rows=None) -> list:
        pick = (lambda v: v) if rows is None else (lambda v: [v[i] for i in rows])
        return time_columns(pick(self.seq), pick(self.wall), pick(self.sim_us) if timed else None)


# ---------------------------------------------------------------------- the file
