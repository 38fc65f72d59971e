"""MAVLink 2 frame signing and verification against a key ring, with replay windows.

Wire format (mavlink.io "Message Signing"): a signed frame has bit 0x01 of
``incompat_flags`` set and 13 bytes appended after the CRC: ``link_id`` (1 B), a 48-bit
little-endian ``timestamp`` (10 µs units since 2015-01-01T00:00:00Z) and the first 48
bits of ``SHA-256(secret_key + header + payload + CRC + link_id + timestamp)``. The
CRC covers the header with the signed flag set.

Each sender identity (sysid, compid) has its own 32-byte key (:mod:`messages.keyring`);
a receiver verifies a frame with the key of the identity in its header, so holding one
identity's key forges no other identity's frames.

Replay protection, per the spec: timestamps of one stream strictly increase; a frame
whose timestamp is not above the stream's last accepted one is ``replayed``. The
spec's stream is (sysid, compid, link_id); Zenoh keeps order per key only (one key
per sender and message kind), and frames of one sender on different keys do arrive
out of order (measured: dozens per flight), so here a stream is (sysid, compid,
link_id, message id) -- the message id is in the signed header, so this refuses
every replayed frame the spec's tuple refuses. No stream's window depends on another's
(issue 24: one frame far in the future from any key holder used to set the "local
timestamp" every new stream was judged by): a stream's first frame is judged against the
wall clock only (at most ``max_new_stream_lag_s`` behind, else ``stale``), and no frame
more than ``max_future_s`` ahead of the clock is accepted (``future``). Windows belong to
the sender's key generation, so a rotated key starts fresh. They are persisted
(:class:`ReplayWindows`) with a lease that makes a receiver restarted after a crash
refuse every frame it may have accepted before. Senders persist their own last timestamp
per link and hold an exclusive lock on their link id (:class:`LinkClaim`), so two
processes of one identity never share a stream and a restarted sender never goes back in
time.

The windows are only advanced by correctly signed frames of a sender's own role (the bus
checks signature and role first; pymavlink advances them before checking the signature,
which lets a forged frame push a stream into the future).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import struct
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from messages.dialect import mavlink

SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000  # 10 µs units
MAX_TIMESTAMP = 2**48 - 1
LEASE_S = 1.0  # s: how far a receiver's persisted lease runs ahead of what it accepted
LEASE_UNITS = int(LEASE_S * TIMESTAMP_UNITS_PER_S)

SECURITY_REASONS = (
    "unsigned",  # no signature while signing is required
    "unknown_sender",  # no key in the ring for the frame's (sysid, compid)
    "bad_signature",  # signature does not match the sender's key
    "role",  # correctly signed, but that sender may not send that message kind
    "future",  # timestamp more than max_future_s ahead of the local clock
    "before_restart",  # at or below the floor a receiver restarted after a crash set
    "stale",  # first frame of a stream, timestamp too far behind the local clock
    "replayed",  # timestamp not above the stream's last (its very frame sent again, too)
)


def now_timestamp() -> int:
    """The wall clock as a MAVLink signing timestamp (10 µs units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_S) * TIMESTAMP_UNITS_PER_S)


def sign_frame(frame: bytes, secret_key: bytes, link_id: int, timestamp: int) -> bytes:
    """``frame`` (one unsigned MAVLink 2 frame, CRC valid) signed with ``secret_key``.

    Sets the signed flag, recomputes the CRC over the new header and appends link id,
    timestamp and signature (13 bytes).
    """
    buf = bytearray(frame)
    if buf[2] & SIGNED_FLAG:
        raise ValueError("frame is already signed")
    mlen = buf[1]
    crc_end = HEADER_LEN + mlen
    if len(buf) != crc_end + CRC_LEN:
        raise ValueError(f"not one unsigned MAVLink 2 frame ({len(buf)} bytes)")
    msg_id = buf[7] | (buf[8] << 8) | (buf[9] << 16)
    buf[2] |= SIGNED_FLAG
    crc = mavlink.x25crc(buf[1:crc_end])
    crc.accumulate(bytes([mavlink.mavlink_map[msg_id].crc_extra]))
    struct.pack_into("<H", buf, crc_end, crc.crc)
    buf += bytes([link_id]) + timestamp.to_bytes(6, "little")
    buf += hashlib.sha256(secret_key + buf).digest()[:6]
    return bytes(buf)


def signature_fields(frame: bytes) -> tuple[int, int]:
    """(link_id, timestamp) of a signed frame."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


def signature_matches(frame: bytes, secret_key: bytes) -> bool:
    """True if the 48-bit signature of the signed ``frame`` was made with ``secret_key``."""
    return hashlib.sha256(secret_key + frame[:-6]).digest()[:6] == frame[-6:]


# --------------------------------------------------------------------------- state files


def _open_private(path: Path, flags: int) -> int:
    """``os.open(path, flags | O_CREAT, 0o600)``; a file root creates goes to the owner of its
    directory (a healthcheck runs as root in a container whose node has dropped to a user:
    the state must stay that user's)."""
    fd = os.open(path, flags | os.O_CREAT, 0o600)
    if os.geteuid() == 0:
        owner = os.stat(Path(path).parent)
        os.fchown(fd, owner.st_uid, owner.st_gid)
    return fd


def _mkdir_private(path: Path) -> None:
    """``mkdir -p`` (0700) of a state directory; each directory root makes goes to the owner
    of the directory it is made in."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for made in reversed(missing):
        made.mkdir(mode=0o700, exist_ok=True)
        if os.geteuid() == 0:
            owner = made.parent.stat()
            os.chown(made, owner.st_uid, owner.st_gid)


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically, readable by the owner only."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    fd = _open_private(tmp, os.O_WRONLY | os.O_TRUNC)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


@contextlib.contextmanager
def _locked(lock_path: Path):
    fd = _open_private(lock_path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class LinkClaim:
    """An exclusive link id of one sender identity and its persisted last timestamp.

    ``state_dir/links/<sysid>-<compid>-<link>`` holds the last timestamp used on that
    link; an ``flock`` on it marks the link as taken by a live process (released when
    the process ends, however it ends). The lowest free link id is claimed.
    """

    def __init__(self, state_dir: Path, sysid: int, compid: int) -> None:
        links = Path(state_dir) / "links"
        _mkdir_private(links)
        for link_id in range(256):
            path = links / f"{sysid}-{compid}-{link_id}"
            fd = _open_private(path, os.O_RDWR)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self.link_id = link_id
            self._fd = fd
            raw = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            self.stored_timestamp = int(raw) if raw.isdigit() else 0
            return
        raise RuntimeError(f"all 256 link ids of {sysid}/{compid} are in use ({links})")

    def store(self, timestamp: int) -> None:
        """Persist ``timestamp`` as the last one used on this link."""
        data = f"{timestamp}\n".encode()
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, data, 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class FrameSigner:
    """Signs the outgoing frames of one identity: its key, its link id, its timestamps.

    Timestamps: max(wall clock, last + 1) per frame, starting above the link's stored
    timestamp; stored again at most every ``store_interval_s`` and on :meth:`close`.
    Thread-safe.
    """

    def __init__(self, secret_key: bytes, claim: LinkClaim, store_interval_s: float = 1.0) -> None:
        if len(secret_key) != 32:
            raise ValueError("MAVLink 2 signing keys are 32 bytes")
        self._key = secret_key
        self._claim = claim
        self.link_id = claim.link_id
        self._timestamp = claim.stored_timestamp
        self._interval = store_interval_s
        self._stored_at = 0.0
        self._lock = threading.Lock()

    def sign(self, frame: bytes) -> bytes:
        with self._lock:
            ts = max(now_timestamp(), self._timestamp + 1)
            if ts > MAX_TIMESTAMP:
                raise RuntimeError("signing timestamp exhausted")
            self._timestamp = ts
            now = time.monotonic()
            if now - self._stored_at >= self._interval:
                self._stored_at = now
                self._claim.store(ts)
        return sign_frame(frame, self._key, self.link_id, ts)

    def close(self) -> None:
        with self._lock:
            self._claim.store(self._timestamp)
            self._claim.release()


class ReplayWindows:
    """Last accepted timestamp per stream (sysid, compid, link_id, msgid), persisted.

    A stream's window belongs to one key generation (``generations``: {identity: key
    fingerprint}): a frame signed with a rotated key never meets a window its predecessor
    moved, so a rotation starts fresh. ``path`` (JSON ``{"floor": ts, "windows":
    {"<fingerprint>:<sysid>-<compid>-<link>-<msgid>": ts}}``) is shared by the processes of
    one receiving identity: :meth:`save` merges with what is on disk (max per stream)
    under a lock. ``path=None``: memory only.

    Checks of a correctly signed frame, in order (drop reasons): ``future`` (more than
    ``max_future_s`` ahead of the wall clock: no frame, however signed, moves a window
    beyond what the real senders will reach within seconds); ``before_restart`` (at or below
    the restart floor, below); ``stale`` (a stream's first frame more than
    ``max_new_stream_lag_s`` behind the wall clock, the spec's rule, judged against the
    clock only, never against other streams); ``replayed`` (not above the stream's last,
    including the stream's last frame itself sent again on the same delivery path ``via``).
    That frame on another ``via`` (a second local Zenoh subscriber; ``via=None``: path
    unknown) is ``"duplicate"``: not to be handed on twice, and no refusal.

    Crash safety: each process holds a lease slot ``<path stem>.lease.<n>`` (flock while it
    lives) holding a timestamp at or above every frame it accepted (renewed, by
    ``LEASE_S``, before a frame above it is accepted); a clean :meth:`close` saves and
    empties it. A process starting finds the slots of processes that died without closing
    and takes the highest lease as the floor (persisted in the file for the other processes
    of the identity): every frame accepted after the last save, and lost with the crash, is
    refused, and the real senders, whose timestamps follow the clock, are above it within
    ``LEASE_S`` of the crash.
    """

    def __init__(
        self,
        path: Path | None,
        max_new_stream_lag_s: float,
        max_future_s: float = 5.0,
        generations: Mapping[tuple[int, int], str] | None = None,
    ) -> None:
        self._path = None if path is None else Path(path)
        self._lag = int(max_new_stream_lag_s * TIMESTAMP_UNITS_PER_S)
        self._ahead = int(max_future_s * TIMESTAMP_UNITS_PER_S)
        self._generations = None if generations is None else dict(generations)
        self._last: dict[tuple, int] = {}
        self._last_seen: dict[tuple, tuple[bytes, int | None]] = {}
        self.floor = 0
        self._lease = 0
        self._lease_fd: int | None = None
        self._dirty = False
        self._lock = threading.Lock()
        if self._path is not None:
            _mkdir_private(self._path.parent)
            with _locked(self._lock_path):
                dead_lease = self._claim_lease()
                self.floor, self._last = self._read()
                if dead_lease > self.floor:
                    self.floor = dead_lease
                    self._write_merged({}, self.floor)

    @property
    def _lock_path(self) -> Path:
        return self._path.with_name(self._path.name + ".lock")

    def _generation(self, sysid: int, compid: int) -> str:
        if self._generations is None:
            return ""
        return self._generations.get((sysid, compid), "?")

    def _claim_lease(self) -> int:
        """Take a free lease slot (caller holds the file lock); the highest lease left by a
        process that ended without closing (0: none), whose slot is emptied."""
        dead = 0
        for slot in sorted(self._path.parent.glob(f"{self._path.stem}.lease.*")):
            fd = _open_private(slot, os.O_RDWR)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)  # a live process's
                continue
            raw = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            dead = max(dead, int(raw) if raw.isdigit() else 0)
            os.ftruncate(fd, 0)
            if self._lease_fd is None:
                self._lease_fd = fd
            else:
                os.close(fd)
        n = 0
        while self._lease_fd is None:
            slot = self._path.with_name(f"{self._path.stem}.lease.{n}")
            if not slot.exists():
                fd = _open_private(slot, os.O_RDWR)
                fcntl.flock(fd, fcntl.LOCK_EX)
                self._lease_fd = fd
            n += 1
        return dead

    def _read(self) -> tuple[int, dict[tuple, int]]:
        """(floor, windows of the current key generations) on disk.

        A file of the first format (``{"sysid-compid-link-msgid": ts}``, no generations)
        is taken as the current generation, except windows beyond ``max_future_s`` ahead of
        the clock: those only a poisoning frame could have set.
        """
        try:
            raw = json.loads(self._path.read_text())
        except FileNotFoundError:
            return 0, {}
        except (OSError, ValueError) as exc:
            raise ValueError(f"{self._path}: unreadable replay state ({exc})") from None
        if not isinstance(raw, dict):
            raise ValueError(f"{self._path}: unreadable replay state (not an object)")
        legacy = "windows" not in raw
        floor = raw.get("floor", 0)
        limit = now_timestamp() + self._ahead
        out = {}
        for k, v in (raw if legacy else raw["windows"]).items():
            gen, _, stream = k.rpartition(":") if not legacy else ("", "", k)
            parts = stream.split("-")
            if len(parts) != 4 or not all(p.isdigit() for p in parts) or not isinstance(v, int):
                continue
            ids = tuple(int(p) for p in parts)
            if legacy:
                if v > limit:
                    continue
                gen = self._generation(*ids[:2])
            elif gen != self._generation(*ids[:2]):
                continue  # another key generation's window
            out[(gen, *ids)] = v
        return (floor if isinstance(floor, int) else 0), out

    def check(
        self, stream: tuple[int, ...], timestamp: int, signature: bytes, via: int | None = None
    ) -> str | None:
        """Accept a correctly signed, in-role frame's timestamp (None) or give the reason
        (class doc; ``"duplicate"`` is no refusal). ``via``: the local delivery path."""
        now = now_timestamp()
        with self._lock:
            if timestamp > now + self._ahead:
                return "future"
            if timestamp <= self.floor:
                return "before_restart"
            full = (self._generation(*stream[:2]), *stream)
            last = self._last.get(full)
            if last is None:
                if timestamp + self._lag < now:
                    return "stale"
            elif timestamp <= last:
                seen = self._last_seen.get(full)
                if timestamp == last and seen is not None and seen[0] == signature:
                    if via is None or seen[1] != via:
                        return "duplicate"
                return "replayed"
            if max(now, timestamp) > self._lease:
                self._renew(max(now, timestamp) + LEASE_UNITS)
            self._last[full] = timestamp
            self._last_seen[full] = (signature, via)
            self._dirty = True
            return None

    def _renew(self, lease: int) -> None:
        """Persist a lease above every frame about to be accepted (caller holds the lock)."""
        self._lease = lease
        if self._lease_fd is not None:
            os.ftruncate(self._lease_fd, 0)
            os.pwrite(self._lease_fd, f"{lease}\n".encode(), 0)

    def _write_merged(self, mine: dict[tuple, int], floor: int) -> None:
        """Merge ``mine`` and ``floor`` into the file (caller holds the file lock)."""
        if self._path is None:  # (callers only merge into a persisted state)
            return
        try:
            old_floor, merged = self._read()
        except ValueError:
            old_floor, merged = 0, {}
        for stream, ts in mine.items():
            merged[stream] = max(ts, merged.get(stream, 0))
        windows = {f"{s[0]}:{'-'.join(map(str, s[1:]))}": t for s, t in sorted(merged.items())}
        text = json.dumps({"floor": max(floor, old_floor), "windows": windows})
        _write_private(self._path, text)

    def save(self) -> None:
        """Write the windows (merged with the file's, max per stream) if they changed."""
        if self._path is None:
            return
        with self._lock:
            if not self._dirty:
                return
            self._dirty = False
            mine = dict(self._last)
        with _locked(self._lock_path):
            self._write_merged(mine, self.floor)

    def close(self) -> None:
        """Save, then empty and release the lease: a clean stop leaves no restart floor."""
        self.save()
        with self._lock:
            fd, self._lease_fd = self._lease_fd, None
        if fd is not None:
            os.ftruncate(fd, 0)
            os.close(fd)
