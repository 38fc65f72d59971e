"""One MAVLink 2 frame <-> one message, with typed errors and optional signing.

Every bus payload is exactly one frame. :meth:`Codec.decode` validates the frame
itself (magic, length, flags, message id, CRC with CRC_EXTRA, signature) before
handing the payload to the generated unpacker, so every failure has a reason from
:data:`DECODE_REASONS` and nothing else escapes.

Signing (MAVLink 2): with ``signing_key`` set, outgoing frames carry link id, a
48-bit timestamp (10 µs units since 2015-01-01, started from the wall clock and
incremented per frame) and the SHA-256 signature; incoming signed frames are
verified against the key. Timestamps are not checked for replay. With
``require_signed``, unsigned frames are rejected.
"""

from __future__ import annotations

import hashlib
import struct
import threading
import time

from messages.dialect import mavlink

MAGIC_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch

DECODE_REASONS = (
    "truncated",  # shorter than the header or than the length the header announces
    "bad_magic",  # first byte is not 0xFD (MAVLink 1 frames are not accepted)
    "bad_flags",  # incompat_flags other than SIGNED
    "trailing_bytes",  # longer than the length the header announces
    "unknown_id",  # message id not in the dialect
    "bad_length",  # payload length 0 or longer than the message's payload
    "bad_crc",  # checksum (with CRC_EXTRA) does not match
    "bad_signature",  # signed with another key
    "unsigned",  # unsigned frame while require_signed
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

    def __init__(
        self,
        sysid: int,
        compid: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
        require_signed: bool = False,
    ) -> None:
        if not (0 < sysid < 256 and 0 <= compid < 256):
            raise ValueError(f"sysid must be 1..255 and compid 0..255, got {sysid}, {compid}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("MAVLink 2 signing keys are 32 bytes")
        if not 0 <= link_id < 256:
            raise ValueError(f"link_id must be 0..255, got {link_id}")
        if require_signed and signing_key is None:
            raise ValueError("require_signed needs a signing_key")
        self.sysid = sysid
        self.compid = compid
        self.signing_key = signing_key
        self.require_signed = require_signed
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
        # Decoding uses its own unsigned MAVLink object: signatures are checked here.
        self._unpacker = mavlink.MAVLink(None)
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
        if signed and self.signing_key is not None:
            digest = hashlib.sha256(self.signing_key + buf[:-6]).digest()[:6]
            if digest != buf[-6:]:
                raise DecodeError("bad_signature", cls.msgname)
        if not signed and self.require_signed:
            raise DecodeError("unsigned", cls.msgname)
        try:
            msg = self._unpacker.decode(bytearray(buf))
        except (mavlink.MAVError, struct.error, ValueError, TypeError) as exc:
            raise DecodeError("bad_payload", str(exc)) from None
        msg._signed = signed and self.signing_key is not None  # True = signature verified
        if msg._signed:
            msg._link_id = buf[-13]
        return msg
