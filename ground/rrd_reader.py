"""Read a recording of :mod:`recorder.node` back with rerun's own reader (``rerun.chunk``).

The raw rows (``bus/<sysid>/<compid>/<NAME>``, one per message, components
``<NAME>.<field>``) come back as
:class:`MessageTable` columns in arrival order (timeline ``msg_seq``); static AnyValues
(``static/flight``, ``static/vehicle``, ``static/bounds``, ``static/recording``) as plain dicts.
``static/recording`` ``end`` says how the file was closed (:func:`recorder.node.merge_segments`):
``closed`` (its flight ended), ``next_flight``, ``recorder_stop``, or ``recovered`` (the recorder
died: the recording is cut). A path whose file is still being written (its
``<path>.segments/`` folder exists) is read from the segments written so far.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

STATIC_ENTITIES = (
    "static/flight",
    "static/vehicle",
    "static/bounds",
    "static/recording",
    "static/plant",  # the simulator's TANDEM_PLANT fields (what it integrates)
)
SEGMENTS_SUFFIX = (
    ".segments"  # recorder/segments.py's (the reader imports no writer; a test ties them)
)
META_COLUMNS = {"rerun.controls.RowId", "msg_seq", "sim_time", "log_time", "wall_time"}


@dataclass
class MessageTable:
    """Rows of one message kind from one sender, sorted by arrival (``seq``)."""

    seq: np.ndarray  # (n,) int64, arrival order in the recorder
    wall_ns: np.ndarray  # (n,) int64, wall-clock arrival, ns since the Unix epoch
    fields: dict[str, np.ndarray | list[Any]] = field(default_factory=dict)  # (n,), (n, k), list

    def __len__(self) -> int:
        return len(self.seq)

    def row(self, i: int) -> dict:
        """Field values of row ``i`` (arrays for array fields)."""
        return {k: v[i] for k, v in self.fields.items()}


@dataclass
class Recording:
    path: Path
    messages: dict[str, MessageTable]  # "sysid/compid/NAME" -> table
    static: dict[str, dict]  # "flight", "vehicle", "bounds", "recording", "plant" -> {name: value}

    def table(self, sender: tuple[int, int], name: str) -> MessageTable:
        """Rows of ``name`` from ``sender`` (an empty table if there are none)."""
        empty = MessageTable(np.zeros(0, np.int64), np.zeros(0, np.int64), {})
        return self.messages.get(f"{sender[0]}/{sender[1]}/{name}", empty)

    def message_count(self) -> int:
        return sum(len(t) for t in self.messages.values())


def _column_values(col: pa.ChunkedArray | pa.Array):
    """(n,) or (n, k) numpy for numeric list columns of equal lengths; else a list."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    values = arr.flatten()
    lengths = np.diff(np.asarray(arr.offsets))
    if pa.types.is_string(values.type) or pa.types.is_large_string(values.type):
        flat = values.to_pylist()
        return [flat[o : o + n][0] if n == 1 else flat[o : o + n] for o, n in _spans(lengths)]
    flat = values.to_numpy(zero_copy_only=False)
    if lengths.size and np.all(lengths == lengths[0]):
        k = int(lengths[0])
        return flat.reshape(len(lengths), k)[:, 0] if k == 1 else flat.reshape(len(lengths), k)
    return [flat[o : o + n] for o, n in _spans(lengths)]


def _spans(lengths):
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return zip(offsets[:-1].tolist(), lengths.tolist(), strict=True)


def read_recording(path: str | Path) -> Recording:
    """Every raw message row and the static values of the file's first recording store."""
    path = Path(path)
    batches: dict[str, list[pa.RecordBatch]] = {}
    static: dict[str, dict] = {}
    for chunk in _chunks(path):
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("bus/"):
            batches.setdefault(entity.removeprefix("bus/"), []).append(chunk.to_record_batch())
        elif chunk.is_static and entity in STATIC_ENTITIES:
            rb = chunk.to_record_batch()
            static.setdefault(entity.removeprefix("static/"), {}).update(
                {
                    name.split(".", 1)[-1]: _column_values(rb.column(name))[-1]
                    for name in rb.schema.names
                    if name not in META_COLUMNS
                }
            )  # rerun may split one static row over several chunks
    messages = {name: _table(parts) for name, parts in batches.items()}
    return Recording(path, messages, static)


def _chunks(path: Path):
    """Chunks of the file, or of its segments while it is being written."""
    segments = path.with_name(path.name + SEGMENTS_SUFFIX)
    if path.exists() or not segments.is_dir():
        yield from RrdReader(path).stream()
        return
    for seg in sorted(segments.glob("*.rrd")):
        try:
            yield from RrdReader(seg).stream()
        except (RuntimeError, OSError):  # the open segment: read up to its last flush
            continue


def _table(batches: list[pa.RecordBatch]) -> MessageTable:
    """One MessageTable from an entity's chunks. Their schemas may differ in timelines, and
    rerun's compaction may put an entity's columns into different chunks: each column is
    gathered by ``msg_seq`` over every chunk that has it."""
    seqs = [np.asarray(b.column("msg_seq").to_numpy(), np.int64) for b in batches]
    walls = [b.column("wall_time").cast(pa.int64()).to_numpy() for b in batches]
    seq, first = np.unique(np.concatenate(seqs), return_index=True)
    wall = np.concatenate(walls)[first]
    columns: dict[str, list] = {}
    for b, s in zip(batches, seqs, strict=True):
        for name in b.schema.names:
            if name not in META_COLUMNS:
                columns.setdefault(name, []).append((s, _column_values(b.column(name))))
    fields: dict[str, np.ndarray | list[Any]] = {}
    for name, parts in columns.items():
        field_name = name.split(".", 1)[-1]  # components are "<MESSAGE_NAME>.<field>"
        s = np.concatenate([p[0] for p in parts])
        order = np.argsort(s, kind="stable")
        if len(s) != len(seq) or not np.array_equal(s[order], seq):
            raise ValueError(f"column {name} does not cover the rows of its entity")
        values = [p[1] for p in parts]
        if (
            all(isinstance(v, np.ndarray) for v in values)
            and len({v.shape[1:] for v in values}) == 1
        ):
            fields[field_name] = np.concatenate(values)[order]
        else:
            flat = [x for v in values for x in v]
            fields[field_name] = [flat[i] for i in order]
    return MessageTable(seq, np.asarray(wall, np.int64), fields)
