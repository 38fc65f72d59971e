"""The compose stack built and flown for real with podman, by docs/compose.md's own commands
(slow; the machine's podman facts are in docs/compose.md, "Containers on these machines").

``.ci/podman-setup.sh`` (podman, runc, a debootstrap base image) prepares the machine; then, in
a temporary copy of the project, the lines of docs/compose.md's podman-compose block run
exactly as written (build, up -d, run --rm gcs ... fly, down). The environment only names the base
image (no registry here), the image tag and free host ports. Then: the flight completed in
real time, the summary names its file by the HOST path, ``./recordings`` (created by the
engine as root) and the file belong to uid 1000, the file passes ``rerun rrd verify`` and
holds the flight, and the web viewer served its page while the stack ran. The image stays
cached between runs (its layers make the next build fast); containers and network go.
"""

from __future__ import annotations

import csv
import os
import re
import shlex
import shutil
import socket
import subprocess
import time
import urllib.request
from collections import Counter
from pathlib import Path
from typing import NamedTuple

import pytest

# the image's build on a new machine (a debootstrap base, the project's install) takes longer
# than pyproject.toml's per-test timeout; its own steps have their own (run's timeouts)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(4800)]

ROOT = Path(__file__).resolve().parent.parent
SETUP = ROOT / ".ci" / "podman-setup.sh"
MARKER = "<!-- podman-compose commands (tests/test_compose_podman.py runs exactly these lines) -->"
IMAGE = "localhost/tandem-compose-test:latest"
NODES = ("sim", "fc", "recorder")
WAYPOINT_SPACING_S = 0.1  # ground.flight.WAYPOINT_SPACING_S
SKIP_CODES = {77: "podman needs root on this machine", 78: "podman cannot be installed here"}
COPY_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", ".ci-venv", "recordings", "__pycache__", "*.rrd", ".pytest_cache",
    ".ruff_cache", "*.egg-info", "build", "dist", "keys",
)  # fmt: skip


def readme_commands() -> list[list[str]]:
    """The command lines of docs/compose.md's podman-compose block, split as a shell would."""
    text = (ROOT / "docs" / "compose.md").read_text()
    block = text.split(MARKER, 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    return [shlex.split(line) for line in block.splitlines() if line.strip()]


def run(cmd, env, cwd, timeout=900, check=True) -> subprocess.CompletedProcess:
    try:
        proc = subprocess.run(
            cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired as exc:  # what it printed before it hung
        out, err = (
            s.decode(errors="replace") if isinstance(s, bytes) else s or ""
            for s in (exc.stdout, exc.stderr)
        )
        tail = f"{out[-4000:]}\n{err[-2000:]}"
        raise AssertionError(f"{cmd} still running after {timeout} s\n{tail}") from None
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


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(env, cwd, containers: list[str], timeout_s=240.0) -> None:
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


def container_exit_code(proc: subprocess.CompletedProcess) -> int | None:
    """The exit code of the container a ``podman-compose run`` ran: podman-compose 1.0.3 prints
    it ("exit code: N") and itself exits 0 whatever the container did."""
    codes = re.findall(r"^exit code: (-?\d+)$", proc.stdout, re.M)
    return int(codes[-1]) if codes else None


def explain(proc: subprocess.CompletedProcess, logs: dict) -> str:
    """A failed container run with what the nodes logged, for an assertion message."""
    tails = {n: (r.stdout + r.stderr)[-1500:] for n, r in logs.items()}
    return f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}\nnode logs: {tails}"


def summary_rows(stdout: str) -> dict[str, str]:
    """``fly``'s printed summary table: {row name: value}."""
    rows = {}
    for line in stdout.splitlines():
        m = re.match(r"^(\S.*?)\s{2,}(\S.*)$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def entity_rows(rrd: Path, env) -> Counter:
    """Rows per entity path of a recording, from ``rerun rrd print``'s chunk summary."""
    out = run(["rerun", "rrd", "print", str(rrd)], env, rrd.parent).stdout
    rows: Counter = Counter()
    for m in re.finditer(r"^Chunk\(\S+\) with (\d+) rows .*? - (/\S+) - ", out, re.M):
        rows[m.group(2)] += int(m.group(1))
    return rows


class Flown(NamedTuple):
    flight: subprocess.CompletedProcess  # podman-compose run ... fly
    project: Path  # the project copy the commands ran in
    env: dict
    page: bytes  # the web viewer's
    logs: dict  # node name: `podman logs` result
    campaign: subprocess.CompletedProcess  # docs/compose.md's campaign run on the compose cluster


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """docs/compose.md's lines: build, keys, up -d, fly, campaign, down; yields a Flown."""
    commands = readme_commands()
    assert [c[:2] for c in commands] == [
        ["podman-compose", commands[0][1]],
        ["podman-compose", "run"],
        ["install", "-d"],
        ["podman-compose", "up"],
        ["podman-compose", "run"],
        ["podman-compose", "run"],
        ["podman-compose", "down"],
    ], commands
    assert commands[0][-1] == "build" and commands[1][-1] == "keys", commands
    assert commands[5][3:5] == ["campaign", "tandem-gcs"], commands
    env = podman_env()
    project = tmp_path_factory.mktemp("compose") / f"tandem{os.getpid()}"  # its project name
    shutil.copytree(ROOT, project, ignore=COPY_IGNORE)
    viewer_port = free_port()
    env.update(
        PWD=str(project),
        TANDEM_IMAGE=IMAGE,
        TANDEM_BASE_IMAGE=env["BASE_IMAGE"],
        TANDEM_ROUTER_PORT=str(free_port()),
        TANDEM_VIEWER_PORT=str(viewer_port),
        TANDEM_VIEWER_GRPC_PORT=str(free_port()),
        TANDEM_MAVLINK_GCS_PORT=str(free_port(socket.SOCK_DGRAM)),
        TANDEM_MAVLINK_API_PORT=str(free_port(socket.SOCK_DGRAM)),
        TANDEM_DASK_PORT=str(free_port()),
        TANDEM_DASK_DASHBOARD_PORT=str(free_port()),
    )
    env.pop("TANDEM_MODE", None)  # the compose default: real time
    build, make_keys, make_store, up, fly, campaign, down = commands
    name = project.name
    down_ran = False
    try:
        run(build, env, project, timeout=2400)
        run(make_keys, env, project)
        run(make_store, env, project)
        run(up, env, project)
        wait_healthy(env, project, [f"{name}_{n}_1" for n in NODES])
        page = urllib.request.urlopen(f"http://127.0.0.1:{viewer_port}/", timeout=30).read()
        flight = run(fly, env, project, timeout=300, check=False)
        cases = run(campaign, env, project, timeout=600, check=False)
        logs = {
            n: run(["podman", "logs", f"{name}_{n}_1"], env, project, check=False)
            for n in ("router", *NODES, "mavlink")
        }
        run(down, env, project)
        down_ran = True
        yield Flown(flight, project, env, page, logs, cases)
    finally:
        if not down_ran:  # a step failed: stop what it left running
            run(["podman-compose", "down", "-t", "30"], env, project, check=False)
        run(["podman", "network", "rm", "-f", f"{name}_default"], env, project, check=False)
        left = run(["podman", "ps", "-a", "--format", "{{.Names}}"], env, project).stdout
        assert name not in left, f"containers left behind: {left}"


def test_flight_completes_through_the_containers_in_real_time(flown):
    stdout = flown.flight.stdout
    assert container_exit_code(flown.flight) == 0, explain(flown.flight, flown.logs)
    rows = summary_rows(stdout)
    assert rows["result"] == "completed", stdout
    assert rows["controller / trajectory"] == "mpc / spiral"
    ticks, sim_s, wall_s = re.match(
        r"(\d+) / ([\d.]+) s / ([\d.]+) s", rows["ticks / sim / wall"]
    ).groups()
    assert float(sim_s) == pytest.approx(10.0, abs=0.5)
    assert float(wall_s) >= 9.5  # real time: paced by the wall clock
    for node in ("sim", "fc"):  # the loops' CAP_SYS_NICE (docker-compose.yml x-loop) was granted
        log = flown.logs[node].stdout + flown.logs[node].stderr
        granted = r"real-time priority: (SCHED_FIFO \d+|SCHED_FIFO refused .*; nice -10 instead)"
        assert re.search(granted, log), log


def test_recording_is_on_the_host_owned_by_the_user_and_holds_the_flight(flown):
    stdout, project, env = flown.flight.stdout, flown.project, flown.env
    assert container_exit_code(flown.flight) == 0, explain(flown.flight, flown.logs)
    recordings = project / "recordings"
    path = Path(summary_rows(stdout)["recording"])
    assert path.parent == recordings and path.name.endswith("-spiral-mpc.rrd")  # the host's path
    assert path.is_file()
    assert recordings.stat().st_uid == 1000 and path.stat().st_uid == 1000
    verify = run(["rerun", "rrd", "verify", str(path)], env, recordings, check=False)
    assert verify.returncode == 0, verify.stderr
    rows = entity_rows(path, env)
    uploaded = round(10.0 / WAYPOINT_SPACING_S) + 1
    items = [n for e, n in rows.items() if e.endswith("/MISSION_ITEM_INT")]
    assert items == [uploaded], rows  # every waypoint the gcs uploaded, recorded once
    ticks = int(summary_rows(stdout)["ticks / sim / wall"].split()[0])
    status = sum(n for e, n in rows.items() if e.endswith("/TANDEM_CONTROLLER_STATUS"))
    states = sum(n for e, n in rows.items() if e.endswith("/TANDEM_SIM_STATE"))
    assert status >= ticks and states >= ticks, rows


def test_the_web_viewer_served_its_page(flown):
    page = flown.page
    assert b"Rerun" in page and b"<html" in page.lower()  # (no headless browser here to render it)


def test_the_bus_is_signed_and_tls_with_the_ring_the_keys_service_made(flown):
    """Security on in compose: the ring in ./keys belongs to the containers' user (uid 1000),
    its private files are owner-only, no node warned that security is off, and the flight
    above crossed the signed, mutual-TLS bus."""
    project, logs = flown.project, flown.logs
    ring = project / "keys"
    files = [p for p in ring.iterdir() if p.is_file()]
    assert len([p for p in files if re.fullmatch(r"\d+-\d+\.key", p.name)]) == 5, files
    assert {p.stat().st_uid for p in files} == {1000}
    assert all(p.stat().st_mode & 0o077 == 0 for p in files if p.name.endswith(".key"))
    assert (ring / "state").stat().st_uid == 1000
    for node, log in logs.items():
        text = log.stdout + log.stderr
        assert log.returncode == 0 and "security is OFF" not in text, (node, text[-2000:])


def test_a_campaign_runs_on_the_compose_clusters_workers_into_the_shared_store(flown):
    """The campaign profile: docs/compose.md's client run flies smoke.toml's two cases on the
    scheduler's workers (each a fresh stack inside its worker), rows in --out, recordings in
    the --store the workers share, all on the host and the containers' user's."""
    cases = flown.campaign
    assert container_exit_code(cases) == 0, explain(cases, flown.logs)
    store = flown.project / "campaign_store"
    with open(store / "smoke" / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["axis.controller"].strip('"') for r in rows) == ["lqr", "mpc"], rows
    assert {r["result"] for r in rows} == {"completed"}, rows
    for row in rows:  # the container's path of the recording, in the shared store
        assert row["recording"] == f"/data/store/recordings/{row['case_id']}.rrd", row
        assert (store / "recordings" / f"{row['case_id']}.rrd").stat().st_size > 0
    assert (store / "smoke" / "results.csv").stat().st_uid == 1000
