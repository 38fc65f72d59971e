"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) answered for a vehicle without files. Pure.

Every request gets an answer at once, so a client falls back to the PARAM and mission
protocols instead of waiting for its retries (MAVProxy asks for ``@PARAM/param.pck`` at
connect; QGroundControl for component metadata). ResetSessions and TerminateSession are ACKed
(no session is ever open); requests naming a path are NAKed FileNotFound, requests on a session
InvalidSession, requests that would write FileProtected, anything else UnknownCommand.
Payload layout (MAVLink FTP): seq u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32, data[239].
"""

from __future__ import annotations

import struct

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251
ACK, NAK = 128, 129
TERMINATE, RESET = 1, 2
READ_PATH = {3, 4, 8, 10, 14}  # ListDirectory, OpenFileRO, RemoveFile, RemoveDirectory, CRC32
ON_SESSION = {5, 7, 15}  # ReadFile, WriteFile, BurstReadFile
WRITE_PATH = {6, 9, 11, 12, 13}  # CreateFile, CreateDirectory, OpenFileWO, Truncate, Rename
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 7, 9, 10


def answer(payload: bytes | list[int]) -> list[int] | None:
    """The response payload (251 ints) to request ``payload``; None for a response or bytes
    too short to hold the header (nothing to answer)."""
    raw = bytes(payload)
    if len(raw) < HEADER.size:
        return None
    seq, session, opcode = HEADER.unpack_from(raw)[:3]
    if opcode >= ACK:
        return None
    if opcode in (TERMINATE, RESET):
        reply, data = ACK, b""
    elif opcode in READ_PATH:
        reply, data = NAK, bytes([ERR_FILE_NOT_FOUND])
    elif opcode in ON_SESSION:
        reply, data = NAK, bytes([ERR_INVALID_SESSION])
    elif opcode in WRITE_PATH:
        reply, data = NAK, bytes([ERR_FILE_PROTECTED])
    else:
        reply, data = NAK, bytes([ERR_UNKNOWN_COMMAND])
    out = HEADER.pack((seq + 1) & 0xFFFF, session, reply, len(data), opcode, 0, 0, 0) + data
    return list(out.ljust(PAYLOAD_LEN, b"\0"))
