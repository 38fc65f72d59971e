"""The PARAM protocol over a small set of real settings. No transport.

Values travel as PARAM_VALUE floats; INT32 parameters are C-cast (AUTOPILOT_VERSION announces
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST). A PARAM_SET of a read-only parameter, of an
unknown one or with an invalid value is refused as the protocol says: the current value is sent
back unchanged (and a STATUSTEXT says why). Writable parameters either change the bridge's own
translation at once (``apply`` returns None) or change the running fc: ``apply`` then returns the
bus command to send, and the new value is confirmed only when the fc accepts it.

:meth:`ParamTable.packed` is the table as the packed parameter file ArduPilot serves over
MAVLink FTP as ``@PARAM/param.pck`` (MAVProxy and QGroundControl read it at connect): a header
(magic 0x671b, the count in the file, the total count; three u16), then per parameter a type
byte (1 int8, 2 int16, 3 int32, 4 float; flags in the high nibble, none here), a byte holding
(the name's new part's length - 1) in the high nibble and the length it shares with the
previous name in the low nibble, the new part, and the value (little-endian).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from messages.dialect import mavlink as mav

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT32 = mav.MAV_PARAM_TYPE_INT32
PACKED_MAGIC = 0x671B  # a packed parameter file without defaults
PACKED_TYPES = {INT32: (3, "<i"), REAL32: (4, "<f")}  # MAV_PARAM_TYPE -> (file type, format)


@dataclass
class Param:
    """One parameter. ``get() -> float``; ``check(value) -> error text or None`` for writable
    ones; ``apply(value) -> None`` (done here) or a ``(command, params7)`` tuple for the fc."""

    name: str
    kind: int
    doc: str
    get: Callable[[], float]
    check: Callable[[float], str | None] | None = None
    apply: Callable[[float], tuple | None] | None = None

    @property
    def writable(self) -> bool:
        return self.apply is not None


@dataclass(frozen=True)
class SetOutcome:
    """Result of a PARAM_SET: ``reply`` PARAM_VALUE to send now (None while the fc decides),
    ``fc_command`` to send to the fc, ``text`` to tell the client why it was refused."""

    reply: object | None
    fc_command: tuple | None = None
    text: str = ""


class ParamTable:
    def __init__(self, params: list[Param]):
        self.params = params
        self._index = {p.name: i for i, p in enumerate(params)}
        for p in params:
            if len(p.name) > 16:
                raise ValueError(f"parameter id {p.name!r} longer than 16 characters")

    def value_message(self, index: int, value: float | None = None):
        p = self.params[index]
        v = p.get() if value is None else value
        return mav.MAVLink_param_value_message(
            p.name.encode(), float(v), p.kind, len(self.params), index
        )

    def list_messages(self) -> list:
        """PARAM_VALUE of every parameter (answer to PARAM_REQUEST_LIST)."""
        return [self.value_message(i) for i in range(len(self.params))]

    def read(self, param_id: str, index: int):
        """PARAM_VALUE for PARAM_REQUEST_READ (by index if >= 0, else by id); None if unknown."""
        if index >= 0:
            return self.value_message(index) if index < len(self.params) else None
        i = self._index.get(param_id)
        return None if i is None else self.value_message(i)

    def set(self, param_id: str, value: float, param_type: int) -> SetOutcome:
        i = self._index.get(param_id)
        if i is None:
            return SetOutcome(None, text=f"param {param_id}: unknown")
        p = self.params[i]
        if not p.writable:
            return SetOutcome(self.value_message(i), text=f"param {param_id} is read-only")
        if not math.isfinite(value):
            return SetOutcome(self.value_message(i), text=f"param {param_id}: value not finite")
        if p.kind == INT32 and value != round(value):
            return SetOutcome(self.value_message(i), text=f"param {param_id}: must be an integer")
        error = p.check(value) if p.check else None
        if error:
            return SetOutcome(self.value_message(i), text=f"param {param_id}: {error}")
        command = p.apply(value)
        if command is not None:
            return SetOutcome(None, fc_command=command)
        return SetOutcome(self.value_message(i))

    def index(self, param_id: str) -> int:
        return self._index[param_id]

    def packed(self) -> bytes:
        """Every parameter's current value as a packed parameter file (module docstring), in
        the table's order (the PARAM protocol's indices)."""
        out = bytearray(struct.pack("<HHH", PACKED_MAGIC, len(self.params), len(self.params)))
        previous = b""
        for p in self.params:
            name = p.name.encode("ascii")
            common = 0
            while (
                common < min(len(name) - 1, len(previous), 15) and name[common] == previous[common]
            ):
                common += 1
            kind, fmt = PACKED_TYPES[p.kind]
            value = p.get()
            new = name[common:]
            out += bytes([kind, (len(new) - 1) << 4 | common]) + new
            out += struct.pack(fmt, round(value) if p.kind == INT32 else value)
            previous = name
        return bytes(out)


def param_id(raw) -> str:
    """PARAM_* param_id field (bytes or str, NUL-padded to 16) as a string."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
