"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) for a vehicle with one read-only file. Pure.

The vehicle serves ``@PARAM/param.pck`` (its parameters as ArduPilot's packed file, built when
it is opened: bridge/params.py), which MAVProxy and QGroundControl read at connect instead of
PARAM_REQUEST_LIST. Every request gets an answer at once: OpenFileRO of that file ACKs with
its size (a query such as ``?withdefaults=1`` is ignored: the file has no defaults, its magic
says so), ReadFile and BurstReadFile send it (a burst in packets of the asked size, the last
marked burst_complete; past the end: NAK EndOfFile), TerminateSession and ResetSessions ACK.
Sessions are the client's numbers (MAVProxy picks them), one table per client. Any other path
is NAKed FileNotFound, a request on a session not open InvalidSession, a write FileProtected,
anything else UnknownCommand.
Payload layout (MAVLink FTP): seq u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32, data[239].
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Hashable

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251
DATA_LEN = PAYLOAD_LEN - HEADER.size  # 239
ACK, NAK = 128, 129
TERMINATE, RESET, OPEN_RO, READ, BURST_READ = 1, 2, 4, 5, 15
READ_PATH = {3, 8, 10, 14}  # ListDirectory, RemoveFile, RemoveDirectory, CalcFileCRC32
WRITE_PATH = {6, 7, 9, 11, 12, 13}  # CreateFile, WriteFile, CreateDirectory, OpenFileWO, ...
ERR_INVALID_SESSION, ERR_END_OF_FILE, ERR_UNKNOWN_COMMAND = 4, 6, 7
ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 9, 10
PARAM_FILE = "@PARAM/param.pck"
MAX_SESSIONS = 4  # per client


class FtpServer:
    """Answers FTP requests; ``files(path) -> bytes | None`` is the content of a path now."""

    def __init__(self, files: Callable[[str], bytes | None]):
        self.files = files
        self._open: dict[Hashable, dict[int, bytes]] = {}  # client -> session -> file

    def answer(self, payload: bytes | list[int], client: Hashable = None) -> list[list[int]]:
        """The response payloads (251 ints each) to request ``payload`` from ``client``; none
        for a response or bytes too short to hold the header."""
        raw = bytes(payload)
        if len(raw) < HEADER.size:
            return []
        seq, session, opcode, size, _, _, _, offset = HEADER.unpack_from(raw)
        if opcode >= ACK:
            return []
        sessions = self._open.setdefault(client, {})

        def reply(kind: int, data: bytes = b"", at: int = 0, complete: int = 0) -> list[int]:
            out = HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(data), opcode, complete, 0, at)
            return list((out + data).ljust(PAYLOAD_LEN, b"\0"))

        def nak(error: int) -> list[list[int]]:
            return [reply(NAK, bytes([error]))]

        if opcode == RESET:
            sessions.clear()
            return [reply(ACK)]
        if opcode == TERMINATE:
            sessions.pop(session, None)
            return [reply(ACK)]
        if opcode == OPEN_RO:
            path = raw[HEADER.size : HEADER.size + size].split(b"\0", 1)[0]
            content = self.files(path.decode("ascii", "replace").split("?", 1)[0])
            if content is None:
                return nak(ERR_FILE_NOT_FOUND)
            if len(sessions) >= MAX_SESSIONS and session not in sessions:
                sessions.pop(next(iter(sessions)))  # the oldest: a client that never closed
            sessions[session] = content
            return [reply(ACK, struct.pack("<I", len(content)))]
        if opcode in (READ, BURST_READ):
            content = sessions.get(session)
            if content is None:
                return nak(ERR_INVALID_SESSION)
            if offset >= len(content):
                return [reply(NAK, bytes([ERR_END_OF_FILE]), at=offset)]
            step = min(size, DATA_LEN) if size else DATA_LEN
            if opcode == READ:
                return [reply(ACK, content[offset : offset + step], at=offset)]
            starts = range(offset, len(content), step)
            return [
                reply(ACK, content[at : at + step], at=at, complete=int(at + step >= len(content)))
                for at in starts
            ]
        if opcode in READ_PATH:
            return nak(ERR_FILE_NOT_FOUND)
        if opcode in WRITE_PATH:
            return nak(ERR_FILE_PROTECTED)
        return nak(ERR_UNKNOWN_COMMAND)
