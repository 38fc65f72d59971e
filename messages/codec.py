"""One MAVLink 2 frame <-> one message, with typed errors.

Every bus payload is exactly one frame. :meth:`Codec.decode` validates the frame
itself (magic, length, flags, message id, CRC with CRC_EXTRA) before handing the
payload to the generated unpacker, so every failure has a reason from
:data:`DECODE_REASONS` and nothing else escapes.

The codec encodes unsigned frames and decodes signed ones without checking the
signature: signing, verification and replay windows are the bus's
(:mod:`messages.signing`), which knows the key ring. Never treat a message from
:meth:`Codec.decode` alone as authenticated.
"""

from __future__ import annotations

import struct
import threading

from messages.dialect import mavlink

MAGIC_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
_HEADER = struct.Struct("<cBBBBBBHB")  # pymavlink's MAVLink 2 header layout
_CRC = struct.Struct("<H")

DECODE_REASONS = (
    "truncated",  # shorter than the header or than the length the header announces
    "bad_magic",  # first byte is not 0xFD (MAVLink 1 frames are not accepted)
    "bad_flags",  # incompat_flags other than SIGNED
    "trailing_bytes",  # longer than the length the header announces
    "unknown_id",  # message id not in the dialect
    "bad_length",  # payload length 0 or longer than the message's payload
    "bad_crc",  # checksum (with CRC_EXTRA) does not match
    "bad_payload",  # the generated unpacker refused the payload
)


class DecodeError(ValueError):
    """A frame that does not decode; ``reason`` is one of :data:`DECODE_REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in DECODE_REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class Codec:
    """Encoder/decoder for one sender identity (sysid, compid).

    ``.mav`` is the generated ``MAVLink`` object: build messages with e.g.
    ``codec.mav.heartbeat_encode(...)`` or the message classes. Thread-safe.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        if not (0 < sysid < 256 and 0 <= compid < 256):
            raise ValueError(f"sysid must be 1..255 and compid 0..255, got {sysid}, {compid}")
        self.sysid = sysid
        self.compid = compid
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._lock = threading.Lock()

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """One MAVLink 2 frame for ``msg`` with this codec's ids and the next sequence number."""
        with self._lock:
            frame = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def decode(self, frame: bytes) -> mavlink.MAVLink_message:
        """The message in ``frame`` (exactly one frame); raises :class:`DecodeError`."""
        buf = bytes(frame)
        if not buf:
            raise DecodeError("truncated", "empty")
        if buf[0] != MAGIC_V2:
            raise DecodeError("bad_magic", f"0x{buf[0]:02x}")
        if len(buf) < HEADER_LEN + CRC_LEN:
            raise DecodeError("truncated", f"{len(buf)} bytes")
        mlen, incompat = buf[1], buf[2]
        if incompat & ~SIGNED_FLAG:
            raise DecodeError("bad_flags", f"incompat_flags 0x{incompat:02x}")
        signed = bool(incompat & SIGNED_FLAG)
        expected = HEADER_LEN + mlen + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if len(buf) < expected:
            raise DecodeError("truncated", f"{len(buf)} of {expected} bytes")
        if len(buf) > expected:
            raise DecodeError("trailing_bytes", f"{len(buf) - expected} after the frame")
        msg_id = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None:
            raise DecodeError("unknown_id", str(msg_id))
        if mlen == 0 or mlen > cls.unpacker.size:
            raise DecodeError("bad_length", f"{cls.msgname} payload {mlen} > {cls.unpacker.size}")
        crc_end = HEADER_LEN + mlen
        crc = mavlink.x25crc(buf[1:crc_end])
        crc.accumulate(bytes([cls.crc_extra]))
        if struct.unpack_from("<H", buf, crc_end)[0] != crc.crc:
            raise DecodeError("bad_crc", cls.msgname)
        try:
            msg = _unpack(cls, buf, crc_end)
        except (mavlink.MAVError, struct.error, ValueError, TypeError) as exc:
            raise DecodeError("bad_payload", str(exc)) from None
        return msg


def frames_of(buf: bytes) -> list[bytes]:
    """The frames a bus payload carries: several when it tiles exactly into whole MAVLink 2
    frames by their headers' lengths (a publisher's batch, :meth:`messages.bus.Bus.publish_batch`),
    else ``[buf]`` (one frame, or bytes that :meth:`Codec.decode` will refuse as they are: a
    frame with trailing bytes stays one bad payload, counted once)."""
    frames, at, n = [], 0, len(buf)
    while at < n:
        if buf[at] != MAGIC_V2 or n - at < HEADER_LEN + CRC_LEN:
            return [buf]
        signed = bool(buf[at + 2] & SIGNED_FLAG)
        end = at + HEADER_LEN + buf[at + 1] + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if end > n:
            return [buf]
        frames.append(buf[at:end])
        at = end
    return frames if len(frames) > 1 else [buf]


_PLANS: dict[type, tuple] = {}


def _plan(cls) -> tuple:
    """(unpacker, payload size, (tuple index, length) per field in constructor order) of a
    message class: pymavlink's own field mapping (``orders``, ``lengths``), computed once."""
    plan = _PLANS.get(cls)
    if plan is None:
        lengths = cls.lengths
        fields = tuple((sum(lengths[:order]), lengths[order]) for order in cls.orders)
        plan = _PLANS[cls] = (cls.unpacker, cls.unpacker.size, fields)
    return plan


def _unpack(cls, buf: bytes, crc_end: int) -> mavlink.MAVLink_message:
    """The message of a frame :meth:`Codec.decode` has checked (length, id, CRC): the same
    object pymavlink's ``MAVLink.decode`` builds (fields, header, ``_msgbuf``, ``_payload``,
    ``_crc``; ``_signed`` False: no key here), without its second header parse, second CRC
    and per-field bookkeeping (tests/test_messages_codec.py compares the two on every
    message of the dialect)."""
    msgbuf = bytearray(buf)
    _, mlen, incompat, compat, seq, src_system, src_component, id_low, id_high = (
        _HEADER.unpack_from(msgbuf)
    )
    unpacker, size, fields = _plan(cls)
    payload = msgbuf[HEADER_LEN:crc_end]
    if len(payload) < size:  # MAVLink 2 drops trailing zero bytes
        payload.extend(bytes(size - len(payload)))
    t = unpacker.unpack(payload)
    values: list[object] = []
    for tip, n in fields:
        value = t[tip]
        if isinstance(value, bytes):
            values.append(value.rstrip(b"\x00"))
        elif n == 1:
            values.append(value)
        else:
            values.append(list(t[tip : tip + n]))
    msg = cls(*values)
    msg._signed = False
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:crc_end]  # (pymavlink's slice)
    msg._crc = _CRC.unpack_from(msgbuf, crc_end)[0]
    msg._header = mavlink.MAVLink_header(
        id_low | (id_high << 16), incompat, compat, mlen, seq, src_system, src_component
    )
    return msg
