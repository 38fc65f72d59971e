"""The key ring: one 32-byte MAVLink 2 signing key per sender identity, in a directory.

Layout: ``<keyring>/<sysid>-<compid>.key``, each 64 hex digits (a newline may follow)
or 32 raw bytes, readable by its owner only (mode 0600, like ssh keys); the directory
itself must not be writable by others. A receiver verifies each frame with the key of
the identity in the frame's header, so a process is given (docker compose: as
secrets) only the keys it signs or verifies with. MAVLink signing is symmetric: a
process that can verify an identity's frames could also forge them, so the
verifying set is the trust boundary (README: Security).

Zenoh TLS (defence in depth, bus.toml ``zenoh_tls``): per identity a self-signed
certificate ``<sysid>-<compid>.crt`` (CN ``tandem-<sysid>-<compid>``) with its private key
``<sysid>-<compid>.tls.key`` (0600), made with the openssl command. The trust file
``ca.pem`` every session loads is the bundle of those certificates themselves (each one its
own trust anchor): it pins each identity to its one current certificate (its public key),
so a rotation (new key pair, new bundle) revokes the old certificate for every process
started after it, and no CA key exists to mint another. A ring of the first layout (one
``ca.key`` signing every certificate) is re-issued by :func:`ensure_tls` and its ``ca.key``
deleted; until then ``ca.key`` is checked like every private key.

Errors are :class:`KeyRingError` (a :class:`~common.config.ConfigError`) naming the file.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import secrets
import stat
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

from common.config import ConfigError
from messages.keys import NodeId

KEY_BYTES = 32
_KEY_NAME = re.compile(r"^(\d{1,3})-(\d{1,3})\.key$")


class KeyRingError(ConfigError):
    """A key ring or key file is missing, malformed or readable by others."""


def key_path(keyring: Path, node: tuple[int, int]) -> Path:
    """Where the key of identity ``node`` (sysid, compid) lives."""
    return Path(keyring) / f"{int(node[0])}-{int(node[1])}.key"


def fingerprint(secret_key: bytes) -> str:
    """A short public name of a key (first 8 bytes of its SHA-256, hex)."""
    return hashlib.sha256(secret_key).hexdigest()[:16]


def _check_private(path: Path, st: os.stat_result, what: str) -> None:
    if st.st_mode & 0o077:
        raise KeyRingError(
            f"{path}: {what} has mode {stat.S_IMODE(st.st_mode):04o}, readable by others; "
            f"it must be readable by its owner only (chmod 600 {path})"
        )
    euid = os.geteuid()
    if euid != 0 and st.st_uid != euid:
        raise KeyRingError(f"{path}: {what} is owned by uid {st.st_uid}, not by this user ({euid})")


def check_dir(keyring: Path) -> None:
    """Refuse a key ring directory that is missing or writable by others."""
    keyring = Path(keyring)
    try:
        st = keyring.stat()
    except FileNotFoundError:
        raise KeyRingError(
            f"{keyring}: no key ring (create one with `tandem-gcs keys create`; "
            "`tandem-gcs up` and `demo` create it on first start)"
        ) from None
    if not stat.S_ISDIR(st.st_mode):
        raise KeyRingError(f"{keyring}: the key ring must be a directory")
    if st.st_mode & 0o022:
        raise KeyRingError(
            f"{keyring}: key ring directory has mode {stat.S_IMODE(st.st_mode):04o}, writable "
            f"by others (chmod 700 {keyring})"
        )


def read_key(path: Path) -> bytes:
    """The key in ``path`` after the permission and format checks."""
    path = Path(path)
    try:
        st = path.stat()
        _check_private(path, st, "key file")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise KeyRingError(f"{path}: key file not found") from None
    except PermissionError:
        raise KeyRingError(f"{path}: key file not readable by this user") from None
    if len(raw) == KEY_BYTES and not re.fullmatch(rb"[0-9a-fA-F]{32}", raw):
        return raw
    text = raw.strip()
    if re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode())
    raise KeyRingError(f"{path}: not a key (expected 64 hex digits or 32 bytes)")


def load_keyring(
    keyring: Path, only: Iterable[tuple[int, int]] | None = None
) -> dict[NodeId, bytes]:
    """{identity: key} of every key file in ``keyring`` (or of the identities ``only``).

    Every key file present is checked, so a loose one is refused even if unused.
    """
    keyring = Path(keyring)
    check_dir(keyring)
    wanted = None if only is None else {NodeId(*n) for n in only}
    ca_key = keyring / CA_KEY
    if ca_key.exists():
        _check_private(ca_key, ca_key.stat(), "CA private key")
    ring: dict[NodeId, bytes] = {}
    for path in sorted(keyring.iterdir()):
        m = _KEY_NAME.match(path.name)
        if not m:
            continue
        node = NodeId(int(m.group(1)), int(m.group(2)))
        secret_key = read_key(path)
        if wanted is None or node in wanted:
            ring[node] = secret_key
    return ring


def _write_new_key(path: Path, replace: bool) -> bytes:
    secret_key = secrets.token_bytes(KEY_BYTES)
    data = (secret_key.hex() + "\n").encode()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    try:
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # atomic create-if-absent: concurrent creators agree
    except FileExistsError:
        return read_key(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return secret_key


def ensure_keyring(keyring: Path, identities: Iterable[tuple[int, int]]) -> list[NodeId]:
    """Create the key ring directory (0700) and any missing key; the identities created.

    Safe to run from several processes at once (each key is created atomically once).
    """
    keyring = Path(keyring)
    keyring.mkdir(parents=True, exist_ok=True, mode=0o700)
    check_dir(keyring)
    created = []
    for node in identities:
        path = key_path(keyring, node)
        if not path.exists():
            _write_new_key(path, replace=False)
            created.append(NodeId(*node))
    return created


def rotate_key(keyring: Path, node: tuple[int, int]) -> bytes:
    """Replace the key of ``node`` by a fresh one (processes holding the old key must restart)."""
    check_dir(keyring)
    return _write_new_key(key_path(keyring, node), replace=True)


def describe(keyring: Path) -> list[tuple[NodeId, str, str]]:
    """(identity, fingerprint, modification time UTC) of every key in the ring."""
    out = []
    for node, secret_key in load_keyring(keyring).items():
        mtime = key_path(keyring, node).stat().st_mtime
        out.append(
            (node, fingerprint(secret_key), time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(mtime)))
        )
    return out


# --------------------------------------------------------------------------- Zenoh TLS

CA_CERT = "ca.pem"  # the trust bundle: every identity's own certificate
CA_KEY = "ca.key"  # the first layout's CA key (re-issued away by ensure_tls)
ROUTER = "router"
_TLS_EXT = (
    "basicConstraints=critical,CA:FALSE",
    "keyUsage=digitalSignature",
    "extendedKeyUsage=serverAuth,clientAuth",
    "subjectAltName=DNS:{cn},DNS:localhost,IP:127.0.0.1",
)


def tls_name(node: tuple[int, int] | str) -> str:
    """File stem and certificate common name of an identity (or ``"router"``)."""
    return ROUTER if node == ROUTER else f"{int(node[0])}-{int(node[1])}"


def common_name(node: tuple[int, int] | str) -> str:
    """The X.509 common name the Zenoh access control matches an identity by."""
    return f"tandem-{tls_name(node)}"


def tls_files(keyring: Path, node: tuple[int, int] | str) -> tuple[Path, Path, Path]:
    """(trust bundle, this identity's certificate, its private key) in ``keyring``."""
    keyring = Path(keyring)
    stem = tls_name(node)
    return keyring / CA_CERT, keyring / f"{stem}.crt", keyring / f"{stem}.tls.key"


def check_tls(keyring: Path, node: tuple[int, int] | str) -> tuple[Path, Path, Path]:
    """:func:`tls_files` after checking they exist and the private key is private."""
    files = tls_files(keyring, node)
    for path in files:
        if not path.is_file():
            raise KeyRingError(
                f"{path}: missing (Zenoh TLS is on: `tandem-gcs keys create` makes the "
                "certificates, or set bus.toml [security] zenoh_tls = false)"
            )
    _check_private(files[2], files[2].stat(), "TLS private key")
    return files


def _openssl(*args: str) -> None:
    try:
        out = subprocess.run(["openssl", *args], capture_output=True, text=True, timeout=60)
    except FileNotFoundError:
        raise KeyRingError(
            "openssl not found: it creates the Zenoh TLS certificates (install it, or set "
            "bus.toml [security] zenoh_tls = false)"
        ) from None
    if out.returncode != 0:
        raise KeyRingError(f"openssl {args[0]} failed: {out.stderr.strip()}")


def _node_of(stem: str) -> tuple[int, int] | str:
    """The identity (or ``"router"``) whose :func:`tls_name` is ``stem``."""
    if stem == ROUTER:
        return ROUTER
    sysid, compid = stem.split("-")
    return NodeId(int(sysid), int(compid))


def _issue(keyring: Path, node: tuple[int, int] | str) -> None:
    """A fresh key pair and self-signed certificate for ``node`` (openssl, EC P-256, 10 years)."""
    _, crt, key = tls_files(keyring, node)
    cn = common_name(node)
    ext = [arg for e in _TLS_EXT for arg in ("-addext", e.format(cn=cn))]
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", str(key), "-out", str(crt), "-days", "3650",
             "-set_serial", str(int.from_bytes(secrets.token_bytes(8), "big")),
             "-subj", f"/CN={cn}", *ext)  # fmt: skip
    key.chmod(0o600)


def revoke_tls(keyring: Path, node: tuple[int, int] | str) -> None:
    """Delete ``node``'s certificate and its key (:func:`ensure_tls` issues anew)."""
    for path in tls_files(keyring, node)[1:]:
        path.unlink(missing_ok=True)


def ensure_tls(keyring: Path, nodes: Iterable[tuple[int, int] | str]) -> list[str]:
    """Issue a certificate (CN ``tandem-<sysid>-<compid>``, self-signed) to every node missing
    one, re-issue those of the first layout's shared CA (whose key is then deleted), and write
    the trust bundle ``ca.pem`` of every certificate in the ring; returns the names issued."""
    keyring = Path(keyring)
    check_dir(keyring)
    created = []
    lock = os.open(keyring / ".tls.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        legacy = (keyring / CA_KEY).exists()
        if legacy:  # every certificate the shared CA signed, not only the nodes asked for
            nodes = dict.fromkeys([*nodes, *(_node_of(c.stem) for c in keyring.glob("*.crt"))])
        for node in nodes:
            _, crt, key = tls_files(keyring, node)
            if crt.exists() and key.exists() and not legacy:
                continue
            _issue(keyring, node)
            created.append(tls_name(node))
        if legacy:
            (keyring / CA_KEY).unlink()
        bundle = "".join(crt.read_text() for crt in sorted(keyring.glob("*.crt")))
        tmp = keyring / f".{CA_CERT}.{os.getpid()}.tmp"
        tmp.write_text(bundle)
        os.replace(tmp, keyring / CA_CERT)
    finally:
        os.close(lock)
    return created
