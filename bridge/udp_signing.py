"""MAVLink 2 signing on tandem-mavlink's UDP links: each link's secret key, the check of
incoming frames and the signing of outgoing ones. No sockets.

A link's key is 32 bytes, the SHA-256 of a passphrase (as MAVProxy's ``signing setup`` /
``signing key`` and pymavlink users derive it). Without a key file the passphrase is derived
from the bridge's own bus key (``255-240.key`` in the key ring), so a ring rotation
(``tandem-gcs keys rotate bridge``) also rotates the UDP keys; ``tandem-mavlink signing show``
prints it. A key set over the air (SETUP_SIGNING) or with ``tandem-mavlink signing set`` is
stored as ``mavlink-<link>.key`` (64 hex digits, mode 0600) in the ring and takes precedence.

Timestamps are MAVLink's: units of 10 us since 2015-01-01 00:00 UTC. A frame is accepted when
its signature matches, its timestamp is past the last accepted one of its stream (link id,
system, component) and, for a stream not seen yet, no more than :data:`WINDOW_S` behind the
wall clock; timestamps more than :data:`WINDOW_S` ahead are refused, so no frame can lock a
stream out. The stream window moves only after the signature checked out.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import time
from dataclasses import dataclass
from pathlib import Path

EPOCH_2015_S = 1420070400.0  # 2015-01-01 00:00:00 UTC, the signing epoch
TICKS_PER_S = 100_000  # timestamp unit: 10 us
WINDOW_S = 60.0  # s, how far a new stream may lag and any stream may lead the wall clock
BUS_KEY_NAME = "255-240.key"  # the bridge's own bus signing key in the ring
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED in incompat_flags

REASONS = ("unsigned", "bad_signature", "replayed", "future", "not_allowed")
"""Why an incoming frame was dropped (counted per link): no signature (or MAVLink 1), a
signature that does not match the key, a timestamp not past its stream's, one too far ahead,
a sender outside the link's allowlist."""


def timestamp_now() -> int:
    """The wall clock as a signing timestamp (10 us since 2015)."""
    return int((time.time() - EPOCH_2015_S) * TICKS_PER_S)


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte secret key of ``passphrase`` (SHA-256, as MAVProxy and QGroundControl)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_file(ring: Path, link: str) -> Path:
    """Where a key set for ``link`` (over the air or by the CLI) is stored."""
    return Path(ring) / f"mavlink-{link}.key"


def derived_passphrase(ring: Path, link: str) -> str | None:
    """The default passphrase of ``link``, from the bridge's bus key; None without that key."""
    bus_key = Path(ring) / BUS_KEY_NAME
    try:
        secret = bus_key.read_bytes()
    except OSError:
        return None
    return hmac.new(secret, f"tandem-mavlink udp {link}".encode(), hashlib.sha256).hexdigest()[:32]


def find_key(ring: Path, link: str) -> tuple[bytes, str] | None:
    """(secret key of ``link``, where it came from): the stored key file, else the key of the
    derived passphrase; None without either. Raises ValueError for a malformed or
    group/world-readable key file."""
    path = key_file(ring, link)
    if path.exists():
        if path.stat().st_mode & 0o077:
            raise ValueError(f"{path}: readable by others (chmod 600)")
        text = path.read_text().strip()
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != 32:
            raise ValueError(f"{path}: must hold 64 hex digits (a 32-byte key)")
        return key, str(path)
    phrase = derived_passphrase(ring, link)
    if phrase is not None:
        return passphrase_key(phrase), f"derived from {Path(ring) / BUS_KEY_NAME}"
    return None


def load_key(ring: Path, link: str) -> tuple[bytes, str]:
    """:func:`find_key`, or else a new random key stored for ``link`` (a ring without bus
    security)."""
    found = find_key(ring, link)
    if found is not None:
        return found
    path = key_file(ring, link)
    key = secrets.token_bytes(32)
    store_key(ring, link, key)
    return key, f"{path} (new)"


def store_key(ring: Path, link: str, key: bytes) -> Path:
    """Write ``key`` as ``link``'s key file (0600, replaced atomically); raises OSError."""
    if len(key) != 32:
        raise ValueError("a MAVLink signing key has 32 bytes")
    path = key_file(ring, link)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    os.replace(tmp, path)
    return path


@dataclass(frozen=True)
class SetupOutcome:
    """What a SETUP_SIGNING came to: the text for the client (refused: ``refused`` set, its
    rate-limit key in ``key``), the key file written, and whether the link takes the key."""

    text: str
    refused: bool = False
    key: str | None = None
    stored: Path | None = None
    rekey: bool = False


def setup_signing(
    ring: Path | None, link: str, key: bytes, from_loopback: bool, link_signs: bool
) -> SetupOutcome:
    """SETUP_SIGNING: a new key for ``link``, taken from a process on this machine (as PX4
    takes it over USB only) and stored in the key ring; an all-zero key is refused (the
    configuration, not the air, turns signing off)."""
    if not from_loopback:
        return SetupOutcome("SETUP_SIGNING refused: only from this machine", True,
                            "setup-signing-remote")  # fmt: skip
    if not any(key) or ring is None:
        return SetupOutcome("SETUP_SIGNING refused: no key, or no key ring", True,
                            "setup-signing-zero")  # fmt: skip
    try:
        path = store_key(ring, link, key)
    except OSError as exc:
        return SetupOutcome(f"SETUP_SIGNING: key not stored ({exc})", True, "setup-signing-store")
    if not link_signs:
        return SetupOutcome(f"{link} link: key stored; signing is off here", stored=path)
    return SetupOutcome(f"{link} link: new signing key", stored=path, rekey=True)


class Verifier:
    """Checks the signature and timestamp of incoming MAVLink 2 frames against one key."""

    def __init__(self, key: bytes):
        self.key = key
        self._last: dict[tuple[int, int, int], int] = {}  # stream -> last accepted timestamp

    def rekey(self, key: bytes) -> None:
        """A new key: every stream starts afresh."""
        self.key = key
        self._last.clear()

    def check(self, frame: bytes, now_ticks: int | None = None) -> str | None:
        """None when ``frame`` (one whole frame as received) is accepted, else the reason."""
        if len(frame) < 12 + SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & SIGNED_FLAG:
            return "unsigned"
        link_id = frame[-13]
        stamp = int.from_bytes(frame[-12:-6], "little")
        expected = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return "bad_signature"
        now = timestamp_now() if now_ticks is None else now_ticks
        window = int(WINDOW_S * TICKS_PER_S)
        if stamp > now + window:
            return "future"
        stream = (link_id, frame[5], frame[6])
        last = self._last.get(stream)
        if (last is not None and stamp <= last) or (last is None and stamp < now - window):
            return "replayed"
        self._last[stream] = stamp
        return None


class Signer:
    """Signs outgoing frames of one pymavlink ``MAVLink`` encoder with ``key`` and ``link_id``."""

    def __init__(self, mav, key: bytes, link_id: int):
        self.mav = mav
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp_now()

    def rekey(self, key: bytes) -> None:
        self.mav.signing.secret_key = key

    def before_pack(self) -> None:
        """Keep the outgoing timestamp at least the wall clock (pymavlink adds 1 per frame)."""
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, timestamp_now())
