"""Checks ``tandem-gcs up`` / ``demo`` make before anything starts (issue 26).

:func:`check_config` loads every file of the config directory with the schema of the process
that reads it (the shared files here, each node's own by that node's ``--check-config``), so a
bad value is a ConfigError naming the file and the key in about a second, before a key ring or a log is
created and before any process is spawned. :func:`taken_ports` finds the stack's listen ports
that something else already holds (another stack, most often): a node started on them would
fail to bind, while the ground's start-up wait heard the other stack's heartbeats.

A check that passed is remembered (:func:`check_key`: the config files' bytes, the code's files,
the preset and the environment it read): the same config on the same code passes again without
its ~0.4 s of checks (issue 27: ``up`` and ``demo`` start that much sooner). Any edit checks
again; a failure is never remembered.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

from common.bounds import load_bounds
from common.config import ConfigError, config_path, resolve_config_dir
from common.reach import load_reach
from common.timing import load_timing
from common.vehicle import load_vehicle
from ground.limits import load_limits
from messages.config import load_bus_config
from messages.ports import shifted

# node role in bus.toml -> the name the launcher gives its process
STACK_ROLES = {"simulator": "sim", "flight": "fc", "recorder": "recorder"}


# Each process checks its own files with its own loaders: its check entry point (tandem-sim
# --check-config, tandem-fc check-config, tandem-mavlink --check-config, tandem-recorder
# --check-config), all four run one after the other in ONE interpreter started for them
# (CHECK_RUNNER): ground/ imports no other process's package (the import rule,
# tests/test_import_rule.py), the check process imports each by its name. One interpreter
# instead of four: numpy, messages/ and common/ loaded once (issue 27: 1.4 -> 0.5 s wall and
# 0.68 -> 0.23 s CPU at load ~15). The shared files (common/, messages/) and the ground
# station's own are checked here.
NODE_CHECKS = (
    ("tandem-sim", "sim", ("--check-config",), True),
    ("tandem-fc", "flight", ("check-config",), True),
    ("tandem-mavlink", "bridge", ("--check-config",), False),
    ("tandem-recorder", "recorder", ("--check-config",), False),
)  # (name, package whose __main__.main(argv) checks, its arguments, takes --preset)
CHECK_TIMEOUT_S = 30.0
PROJECT_ROOT = Path(__file__).resolve().parent.parent
# the packages whose code decides a check's verdict: the nodes' and the shared ones
CHECKED_CODE = ("sim", "flight", "bridge", "recorder", "ground", "common", "messages")
PORT_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")  # (bus.toml's ports checked)
MAX_PASSED_KEPT = 256  # remembered passes on disk (the oldest removed)
# argv[1]: JSON [[package, argv], ...]; prints one JSON line [[exit code, stderr], ...] (each
# check's stdout and stderr captured; an exception is its check's failure, exit 1)
CHECK_RUNNER = """
import contextlib, importlib, io, json, sys
results = []
for package, argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = importlib.import_module(package + ".__main__").main(argv)
        except SystemExit as exc:
            code = exc.code if exc.code is None or isinstance(exc.code, int) else 1
            if not isinstance(exc.code, int | None):
                print(exc.code, file=sys.stderr)
        except Exception as exc:
            code = 1
            print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
    results.append([code or 0, err.getvalue()])
print(json.dumps(results))
"""


def passed_dir() -> Path | None:
    """Where the checks that passed are remembered (one empty file each, named by its key);
    None without a home to keep them in (no HOME and no passwd entry: checked every time)."""
    cache = os.environ.get("XDG_CACHE_HOME")
    if not cache:
        try:
            cache = str(Path.home() / ".cache")
        except RuntimeError:  # (Path.home: no HOME, and the uid has no passwd entry)
            return None
    return Path(cache) / "tandem" / "config-checks"


def check_key(directory: Path, preset: str | None) -> str:
    """What a check's verdict depends on, hashed: the directory and every file in it (names
    and bytes), the preset, the TANDEM_* environment, the machine's ephemeral port range,
    the interpreter, and each source file of :data:`CHECKED_CODE` (path, size, mtime)."""
    digest = hashlib.sha256(repr((sys.version, sys.executable, str(directory), preset)).encode())
    env = sorted((k, v) for k, v in os.environ.items() if k.startswith("TANDEM_"))
    digest.update(repr(env).encode())
    for path in sorted(p for p in directory.iterdir() if p.is_file()):
        digest.update(f"\0{path.name}\0".encode())
        digest.update(path.read_bytes())
    for package in CHECKED_CODE:
        for path in sorted((PROJECT_ROOT / package).rglob("*.py")):
            st = path.stat()
            digest.update(
                f"\0{path.relative_to(PROJECT_ROOT)} {st.st_size} {st.st_mtime_ns}".encode()
            )
    try:
        digest.update(PORT_RANGE_FILE.read_bytes())
    except OSError:
        pass
    return digest.hexdigest()[:40]


def _passed_before(key: str) -> bool:
    """Whether a check of this key passed and was kept (a cache that cannot be read: no)."""
    where = passed_dir()
    try:
        return where is not None and (where / key).is_file()
    except OSError:
        return False


def _remember_pass(key: str) -> None:
    """Keep a passed check's key (a cache that cannot be written is skipped)."""
    try:
        where = passed_dir()
        if where is None:
            return
        where.mkdir(parents=True, exist_ok=True)
        (where / key).touch()
        kept = sorted(where.iterdir(), key=lambda f: f.stat().st_mtime)
        for old in kept[: max(0, len(kept) - MAX_PASSED_KEPT)]:
            old.unlink(missing_ok=True)
    except OSError:  # (another process may remove a file meanwhile)
        pass


def check_config(config_dir: str | Path | None, preset: str | None = None) -> None:
    """Load every config file the stack's processes read, with their own loaders (raises
    ConfigError with the first error: file and key); at once when the same files passed on
    the same code before (:func:`check_key`)."""
    directory = resolve_config_dir(config_dir)
    if not directory.is_dir():
        raise ConfigError(f"{directory}: config directory not found")
    key = check_key(directory, preset)
    if _passed_before(key):
        return
    _run_checks(directory, preset)
    _remember_pass(key)


def _run_checks(directory: Path, preset: str | None) -> None:
    """The checks themselves: the nodes' in one interpreter, the shared files here."""
    checks = []
    for _, package, argv, takes_preset in NODE_CHECKS:
        extra = ("--preset", preset) if preset and takes_preset else ()
        checks.append([package, [*argv, "--config", str(directory), *extra]])
    cmd = [sys.executable, "-c", CHECK_RUNNER, json.dumps(checks)]
    # the nodes' checks run while this process checks the shared files (their error first)
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as run:
        try:
            load_bus_config(directory, verify_keyring=False)
            load_vehicle(directory)
            load_bounds(directory)
            load_timing(directory, preset)
            load_reach(directory)
            load_limits(directory)
            out, err = run.communicate(timeout=CHECK_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise ConfigError(f"the config checks took over {CHECK_TIMEOUT_S:.0f} s") from None
        finally:
            if run.poll() is None:
                run.kill()
    try:
        results = json.loads(out.splitlines()[-1])
    except (IndexError, ValueError):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        raise ConfigError(
            f"the config checks failed (exit {run.returncode}): {lines[-1] if lines else ''}"
        ) from None
    for (name, *_), (code, err) in zip(NODE_CHECKS, results, strict=True):
        if code == 2:
            raise ConfigError(err.strip().removeprefix(f"{name}: config error: "))
        if code != 0:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            raise ConfigError(f"{name}: the config check failed: {lines[-1] if lines else ''}")


def _local_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/`` or ``tls/`` loopback or any-address endpoint, else None."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return None
    host = host.strip("[]")
    if host not in ("127.0.0.1", "localhost", "0.0.0.0", "::", "::1"):
        return None
    return host, int(port)


def endpoint_free(endpoint: str) -> bool:
    """False when ``endpoint`` is a local TCP one whose port something holds now."""
    where = _local_port(endpoint)
    return where is None or not port_in_use(*where)


def port_in_use(host: str, port: int, kind: int = socket.SOCK_STREAM) -> bool:
    """True when ``port`` cannot be bound on ``host`` now (something holds it)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def mavlink_ports(config_dir: str | Path | None, offset: int = 0) -> tuple[str, int, int] | None:
    """(bind host, GCS-link port, API-link port) of mavlink.toml, ports moved by ``offset``;
    None when it cannot be read."""
    try:
        with config_path(config_dir, "mavlink.toml").open("rb") as fh:
            m = tomllib.load(fh)
        host = str(m["bind_host"])
        return host, int(m["gcs_link"]["port"]) + offset, int(m["api_link"]["port"]) + offset
    except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError):
        return None


def mavlink_port_bound(config_dir: str | Path | None, offset: int = 0) -> tuple[int, bool] | None:
    """(tandem-mavlink's GCS-link UDP port, whether something holds it here), or None when
    mavlink.toml cannot be read."""
    ports = mavlink_ports(config_dir, offset)
    if ports is None:
        return None
    return ports[1], port_in_use(ports[0], ports[1], socket.SOCK_DGRAM)


def taken_ports(
    config_dir: str | Path | None,
    mavlink: bool = True,
    viewer_port: int | None = None,
    offset: int = 0,
) -> tuple[list[str], list[str]]:
    """The stack's ports something else holds now, as ``"<port> (<whose>)"``: (those of the
    nodes the stack cannot run without: sim, fc, recorder; those of the optional ones:
    tandem-mavlink's UDP links, the viewer)."""
    required, optional = [], []
    for role, name in STACK_ROLES.items():
        cfg = shifted(load_bus_config(config_dir, node=role, verify_keyring=False), offset)
        for endpoint in cfg.listen:
            where = _local_port(endpoint)
            if where is not None and port_in_use(*where):
                required.append(f"{where[1]} (tandem-{name}, {endpoint})")
    ports = mavlink_ports(config_dir, offset) if mavlink else None
    if ports is not None:  # checked by check_config: its ports are read as they are
        host, *links = ports
        for port in links:
            if port_in_use(host, port, socket.SOCK_DGRAM):
                optional.append(f"{port} (tandem-mavlink, UDP)")
    if viewer_port is not None:
        for port in (viewer_port, viewer_port + 1):
            if port_in_use("127.0.0.1", port):
                optional.append(f"{port} (the viewer)")
    return required, optional
