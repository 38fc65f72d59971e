"""The PARAM protocol over a small set of real settings. No transport.

Values travel in PARAM_VALUE / PARAM_SET's float field encoded as PX4 encodes them (bytewise:
AUTOPILOT_VERSION announces MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): a REAL32 is the
float itself, an INT32 is the int32's four bytes in the field (2 travels as the float 2.8e-45,
not as 2.0). MAVSDK, MAVProxy and QGroundControl read and write a vehicle whose HEARTBEAT says
PX4 that way. A PARAM_SET is decoded by the type it names: INT32 bytewise, REAL32 as the
number (MAVProxy sends every set as REAL32 after loading the parameter file over FTP; PX4 itself
ignores such a set of an INT32 parameter); any other type is refused. The int32 values whose
bytes are a signalling NaN (0x7F800001-0x7FBFFFFF, 0xFF800001-0xFFBFFFFF) cannot pass through
a Python float unchanged, so none is sent (:func:`int32_to_wire` raises) and none is valid for
any parameter here. A PARAM_SET of a read-only parameter, of an unknown one, of another type or
with an invalid value is refused as the protocol says: the current value is sent back unchanged
(and a STATUSTEXT says why). Writable parameters either change the bridge's own translation at
once (``apply`` returns None) or change the running fc: ``apply`` then returns the bus command
to send, and the new value is confirmed only when the fc accepts it.

:meth:`ParamTable.packed` is the table as the packed parameter file ArduPilot serves over
MAVLink FTP as ``@PARAM/param.pck`` (MAVProxy and QGroundControl read it at connect): a header
(magic 0x671b, the count in the file, the total count; three u16), then per parameter a type
byte (1 int8, 2 int16, 3 int32, 4 float; flags in the high nibble, none here), a byte holding
(the name's new part's length - 1) in the high nibble and the length it shares with the
previous name in the low nibble, the new part, and the value (little-endian, an int32 as an
int32: the file needs no float encoding).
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


def int32_to_wire(value: int) -> float:
    """The float field whose four bytes are the int32 ``value``'s (PX4's bytewise encoding);
    ValueError for a value out of int32 range or one whose bytes are a signalling NaN."""
    try:
        wire = struct.unpack("<f", struct.pack("<i", value))[0]
    except struct.error as e:
        raise ValueError(f"{value} is not an int32") from e
    if wire_to_int32(wire) != value:
        raise ValueError(f"int32 {value:#x} is a signalling NaN as a float: it would not survive")
    return wire


def wire_to_int32(wire: float) -> int:
    """The int32 whose bytes a float field carries (inverse of :func:`int32_to_wire`)."""
    return struct.unpack("<i", struct.pack("<f", wire))[0]


def type_name(param_type: int) -> str:
    """``MAV_PARAM_TYPE`` value as its short name (INT32, REAL32, ...)."""
    entry = mav.enums["MAV_PARAM_TYPE"].get(param_type)
    return entry.name.removeprefix("MAV_PARAM_TYPE_") if entry else f"type {param_type}"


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
        wire = int32_to_wire(round(v)) if p.kind == INT32 else float(v)
        return mav.MAVLink_param_value_message(
            p.name.encode(), wire, p.kind, len(self.params), index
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

    def set(self, param_id: str, wire: float, param_type: int) -> SetOutcome:
        """PARAM_SET of ``param_id`` to the float field ``wire`` sent as ``param_type``."""
        i = self._index.get(param_id)
        if i is None:
            return SetOutcome(None, text=f"param {param_id}: unknown")
        p = self.params[i]
        if not p.writable:
            return SetOutcome(self.value_message(i), text=f"param {param_id} is read-only")
        if param_type not in (p.kind, REAL32):
            text = f"param {param_id} is {type_name(p.kind)}, sent as {type_name(param_type)}"
            return SetOutcome(self.value_message(i), text=text)
        value = float(wire_to_int32(wire)) if param_type == INT32 else wire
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
