"""Messages of one kind as numpy columns, decoded together from their wire payloads.

A batch of N messages of one MAVLink class becomes one numpy record array in the message's
wire layout (fields in wire order, little endian, packed), so each field is a column: (N,)
for scalars, (N, k) for arrays of k, (N,) bytes for char arrays, in the wire's type (float32,
uint16, ...). One ``np.frombuffer`` instead of reading every field of every message object:
the recorder's writer uses it for a batch's raw rows and views.
"""

from __future__ import annotations

import functools
import re

import numpy as np

_WIRE_TYPES = {  # struct format code -> numpy type (MAVLink payloads are little endian)
    "Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2",
    "B": "u1", "b": "i1", "f": "<f4", "d": "<f8", "c": "S1",
}  # fmt: skip


@functools.cache
def wire_dtype(cls) -> np.dtype:
    """The payload layout of message class ``cls`` as a numpy record: fields in wire order,
    packed; (k,) arrays for array fields, ``S<k>`` for char arrays."""
    codes = re.findall(r"\d*([a-zA-Z])", cls.unpacker.format.lstrip("<>=!"))
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields: list[tuple] = []
    for name, code in zip(cls.ordered_fieldnames, codes, strict=True):
        k = length[name]
        if code == "s":
            fields.append((name, f"S{k}"))
        elif k:
            fields.append((name, _WIRE_TYPES[code], (k,)))
        else:
            fields.append((name, _WIRE_TYPES[code]))
    dtype = np.dtype(fields)
    assert dtype.itemsize == cls.unpacker.size, cls.msgname
    return dtype


def _payload(msg) -> bytes:
    """The wire payload of ``msg``: from its frame when it came off the bus (MAVLink 2 drops
    trailing zero bytes), else packed from its fields (a message made in this process)."""
    frame = getattr(msg, "_msgbuf", None)
    if frame:
        return bytes(frame[10 : 10 + frame[1]])
    values: list[object] = []
    for name in msg.ordered_fieldnames:
        value = getattr(msg, name)
        if isinstance(value, str):
            value = value.encode("utf-8")
        values.extend(value) if isinstance(value, list | tuple) else values.append(value)
    return msg.unpacker.pack(*values)


def wire_columns(msgs: list) -> dict[str, np.ndarray]:
    """The fields of messages of one kind, decoded together from their payloads:
    {field: (n,) or (n, k) array of the wire type; char arrays (n,) bytes}."""
    dtype = wire_dtype(type(msgs[0]))
    size = dtype.itemsize
    buf = bytearray()
    for m in msgs:
        payload = _payload(m)
        buf += payload
        buf += bytes(size - len(payload))
    rows = np.frombuffer(bytes(buf), dtype)
    return {name: rows[name] for name in msgs[0].fieldnames}
