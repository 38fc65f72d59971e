"""The compose stack built and flown for real with podman (slow; DESIGN.md §9).

In a temporary copy of the project: ``.ci/podman-setup.sh`` (podman, runc, debootstrap base
image), ``podman build`` of the Dockerfile from that base, ``podman-compose up -d`` of
router, sim, fc, recorder, the nodes' healthchecks, a short spiral flown by the ``gcs``
service, ``podman-compose down``; then the recording in ./recordings must pass
``rerun rrd verify`` and hold the flight. The stack runs as users get it: real time, the
compose default. Containers, network and the image are removed afterwards; the cached base
image stays.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
SETUP = ROOT / ".ci" / "podman-setup.sh"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
NODES = ("sim", "fc", "recorder")
FLIGHT_S = 10.0
WAYPOINT_SPACING_S = 0.1  # ground.cli.WAYPOINT_SPACING_S: the waypoint count is duration / 0.1 + 1
SKIP_CODES = {77: "podman needs root on this machine", 78: "podman cannot be installed here"}
COPY_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", ".ci-venv", "recordings", "__pycache__", "*.rrd", ".pytest_cache",
    ".ruff_cache", "*.egg-info", "build", "dist",
)  # fmt: skip


def run(cmd, env, cwd, timeout=600, check=True) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{cmd} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def podman_env() -> dict[str, str]:
    """Environment with CONTAINERS_CONF and BASE_IMAGE from the setup script (or skip)."""
    if shutil.which("apt-get") is None and shutil.which("podman") is None:
        pytest.skip("podman cannot be installed: no podman and no apt-get")
    proc = subprocess.run(["bash", str(SETUP)], capture_output=True, text=True, timeout=1200)
    if proc.returncode in SKIP_CODES:
        pytest.skip(f"{SKIP_CODES[proc.returncode]}: {proc.stderr.strip()[-300:]}")
    assert proc.returncode == 0, f"podman-setup.sh failed:\n{proc.stderr[-3000:]}"
    env = dict(os.environ)
    env.update(dict(line.split("=", 1) for line in proc.stdout.split() if "=" in line))
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(env, cwd, containers: list[str], timeout_s=180.0) -> None:
    """Run each container's healthcheck (``tandem-gcs ping --node X``) until all pass."""
    pending, deadline = set(containers), time.monotonic() + timeout_s
    while pending:
        for name in sorted(pending):
            if run(["podman", "healthcheck", "run", name], env, cwd, check=False).returncode == 0:
                pending.discard(name)
        if pending and time.monotonic() > deadline:
            logs = {n: run(["podman", "logs", n], env, cwd, check=False).stderr for n in pending}
            raise AssertionError(f"unhealthy after {timeout_s:.0f} s: {logs}")
        time.sleep(2.0)


def entity_rows(rrd: Path, env) -> Counter:
    """Rows per entity path of a recording, from ``rerun rrd print``'s chunk summary."""
    out = run(["rerun", "rrd", "print", str(rrd)], env, rrd.parent).stdout
    rows: Counter = Counter()
    for m in re.finditer(r"^Chunk\(\S+\) with (\d+) rows .*? - (/\S+) - ", out, re.M):
        rows[m.group(2)] += int(m.group(1))
    return rows


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """Build, up, fly, down; yields (fly summary, recordings dir, env)."""
    env = podman_env()
    project = tmp_path_factory.mktemp("compose") / "tandem"
    shutil.copytree(ROOT, project, ignore=COPY_IGNORE)
    recordings = project / "recordings"
    recordings.mkdir()
    os.chown(recordings, 1000, 1000)  # the image's user (compose: TANDEM_UID/TANDEM_GID)
    name = f"tandemtest{os.getpid()}"
    image = f"localhost/tandem-test:{os.getpid()}"
    env.update(TANDEM_IMAGE=image, TANDEM_ROUTER_PORT=str(free_port()))
    env.pop("TANDEM_MODE", None)  # the compose default: real time
    secret = ["--secret", f"id=pipca,src={CA_BUNDLE}"] if CA_BUNDLE.is_file() else []
    compose = ["podman-compose", "-p", name]
    try:
        run(
            ["podman", "build", "--network", "host", *secret, "--build-arg",
             f"BASE_IMAGE={env['BASE_IMAGE']}", "-t", image, "."],
            env, project, timeout=1800,
        )  # fmt: skip
        run([*compose, "up", "-d", "--no-build", "router", *NODES], env, project)
        wait_healthy(env, project, [f"{name}_{n}_1" for n in NODES])
        fly = run(
            [*compose, "run", "--rm", "--no-deps", "gcs", "tandem-gcs", "fly", "spiral",
             "--duration", str(FLIGHT_S), "--json"],
            env, project, timeout=300,
        )  # fmt: skip
        summary = json.loads([ln for ln in fly.stdout.splitlines() if ln.startswith("{")][-1])
        run([*compose, "down", "-t", "30"], env, project)
        yield summary, recordings, env
    finally:
        run([*compose, "down", "-t", "30"], env, project, check=False)
        run(["podman", "network", "rm", "-f", f"{name}_default"], env, project, check=False)
        run(["podman", "rmi", "-f", image], env, project, check=False)
        left = run(["podman", "ps", "-a", "--format", "{{.Names}}"], env, project).stdout
        assert name not in left, f"containers left behind: {left}"


def test_flight_completes_through_the_containers(flown):
    summary, _, _ = flown
    assert summary["result"] == "completed", summary
    assert summary["trajectory"] == "spiral"
    assert summary["sim_s"] == pytest.approx(FLIGHT_S, abs=0.5)
    assert summary["ticks"] >= 0.9 * FLIGHT_S / 0.2
    assert summary["wall_s"] >= FLIGHT_S - 0.5  # real time: paced by the wall clock
    assert summary["max_violation"]["x_m"] <= 0.005


def test_recording_verifies_and_holds_the_flight(flown):
    summary, recordings, env = flown
    files = sorted(recordings.glob("*-spiral-*.rrd"))
    assert len(files) == 1, f"expected one spiral recording, found {sorted(recordings.iterdir())}"
    verify = run(["rerun", "rrd", "verify", str(files[0])], env, recordings, check=False)
    assert verify.returncode == 0, verify.stderr
    rows = entity_rows(files[0], env)
    uploaded = round(FLIGHT_S / WAYPOINT_SPACING_S) + 1
    items = [n for e, n in rows.items() if e.endswith("/MISSION_ITEM_INT")]
    assert items == [uploaded], rows  # every waypoint the gcs uploaded, recorded once
    status = sum(n for e, n in rows.items() if e.endswith("/TANDEM_CONTROLLER_STATUS"))
    states = sum(n for e, n in rows.items() if e.endswith("/TANDEM_SIM_STATE"))
    assert status >= summary["ticks"] and states >= summary["ticks"], rows
