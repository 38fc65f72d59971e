"""Operations, second pass (issue 26): an ``up`` that tells the truth, errors that explain
themselves, quiet when healthy, a ``goto`` that waits; faults tried on purpose.

One lockstep stack (private ports, no tandem-mavlink) carries the process tests in order: a
second ``up`` on its ports, status and the GCS-link notices between commands, goto waited for
and interrupted, then its fc killed mid-flight (``fly`` and ``up`` both name it, exit 3).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.loop_cpu import ENV as LOOP_CPU_ENV
from ground.launcher import error_quote
from tests.sil import BIN, ROOT, gcs, make_config_dir


# --------------------------------------------------------------------- without a stack
def test_a_bad_config_value_is_refused_fast_before_anything_is_created(tmp_path):
    cfg = tmp_path / "config"
    shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
    sim = cfg / "sim.toml"
    text = sim.read_text()
    assert "thrust_coefficient = 1.0" in text
    sim.write_text(text.replace("thrust_coefficient = 1.0", "thrust_coefficient = 1e9", 1))
    t0 = time.monotonic()
    up = gcs(cfg, "up", "--no-mavlink", timeout=60)
    took = time.monotonic() - t0
    assert up.returncode == 2, up.stderr
    assert "sim.toml: plant.thrust_coefficient: 1000000000.0 out of range" in up.stderr
    assert "Traceback" not in up.stderr and "stack up" not in up.stderr
    assert not (cfg / "keys").exists(), "a key ring was created in a directory that failed"
    assert took < 5.0, f"{took:.1f} s to report a bad config (issue 26: was 14.5 s)"


@pytest.mark.parametrize(
    "content, said",
    [
        (b"t,x,y,z\n0,0,0,0\n5,0,\r0,0.5\n", ":3: malformed CSV: a line break"),
        (b"t,x,y,z\n0,0,0,0\n1e300,0,0,0.5\n", ":3: time 1e+300 s is beyond the longest mission"),
    ],
)
def test_csv_faults_exit_2_with_the_csv_named(tmp_path, content, said):
    path = tmp_path / "m.csv"
    path.write_bytes(content)
    out = gcs(tmp_path, "fly", "csv", str(path), timeout=60)  # refused before any session
    assert out.returncode == 2, out.stderr
    assert said in out.stderr and "Traceback" not in out.stderr and "--duration" not in out.stderr


def test_commands_without_a_stack_say_so_at_once(tmp_path):
    cfg = make_config_dir(tmp_path)  # free ports: nothing listens there
    for args in (("status",), ("fly", "spiral")):
        out = gcs(cfg, *args, timeout=60)
        assert out.returncode == 3, out.stderr
        assert "no stack here: nothing listens on tcp/127.0.0.1:" in out.stderr, out.stderr
        assert "(tandem-fc)" in out.stderr and "start one with `tandem-gcs up`" in out.stderr
        assert "(tandem-gcs up)" in out.stderr  # the ground endpoint: where a running up listens


def test_error_quote_gives_a_tracebacks_exception_whole():
    log = [
        "starting",
        "Traceback (most recent call last):",
        '  File "/x/sim/__main__.py", line 56, in main',
        "    with Bus(bus_cfg, Codec(*SIMULATOR)) as bus:",
        "         ^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^",
        '  File "/x/messages/bus.py", line 277, in __init__',
        "    self._session = zenoh.open(zconf)",
        "                    ^^^^^^^^^^^^^^^^^",
        "zenoh.ZError: Can not create a new TLS listener on 127.0.0.1:7471: Address already in use",
    ]
    quote = error_quote(log)
    assert quote.startswith("zenoh.ZError: Can not create a new TLS listener"), quote
    assert "^^^" not in quote and '"/x/messages/bus.py", line 277' in quote
    assert error_quote(["a", "", "b"]) == "a\nb"


def test_plant_factors_have_a_range(tmp_path):
    from common.config import ConfigError
    from sim.config import load_sim_config

    cfg = tmp_path / "config"
    shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
    text = (cfg / "sim.toml").read_text()
    for key, bad in (("thrust_coefficient", "1e9"), ("payload_mass", "0.01")):
        (cfg / "sim.toml").write_text(text.replace(f"{key} = 1.0", f"{key} = {bad}", 1))
        with pytest.raises(ConfigError, match=rf"sim\.toml: plant\.{key}: .* out of range"):
            load_sim_config(cfg)


def test_gusts_filter_as_lfilter_did_without_importing_scipy_signal():
    from scipy.signal import lfilter

    from sim.config import load_sim_config
    from sim.disturbances import Gusts

    cfg = load_sim_config()
    dist = dataclasses.replace(cfg.disturbances, gust_force_std_n=0.3, gust_seed=7)
    gusts = Gusts(dist, 1e-3)
    rng = np.random.default_rng(dist.gust_seed)
    g = np.zeros_like(gusts.current())
    for n in (10, 1, 37):
        xi = rng.standard_normal((n, g.size))
        want, _ = lfilter([gusts._b], [1.0, -gusts._a], xi, axis=0, zi=gusts._a * g[None, :])
        g = want[-1]
        assert np.array_equal(gusts.forces(n), want + gusts._wind)
    probe = (
        "import sys; from sim.config import load_sim_config; from sim.disturbances import Gusts\n"
        "import dataclasses; c = load_sim_config()\n"
        "d = dataclasses.replace(c.disturbances, gust_force_std_n=0.3); Gusts(d, 1e-3).forces(10)\n"
        "assert 'scipy.signal' not in sys.modules, 'scipy.signal imported at a gust step'"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


# ----------------------------------------------------------------------- on one stack
@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """(config dir, up process, its stderr path)."""
    tmp = tmp_path_factory.mktemp("ops26")
    cfg = make_config_dir(tmp)
    err = tmp / "up.err"
    up = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--no-mavlink"]
        + ["--start-timeout", "120"],
        cwd=tmp,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=open(err, "w"),  # noqa: SIM115 (closed with the process)
    )
    try:
        deadline = time.monotonic() + 150
        while "stack up" not in err.read_text():
            assert up.poll() is None and time.monotonic() < deadline, err.read_text()
            time.sleep(0.5)
        yield cfg, up, err
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            up.kill()


def test_a_second_up_on_taken_ports_exits_3_and_starts_nothing(stack):
    cfg, first, _ = stack
    t0 = time.monotonic()
    second = gcs(cfg, "up", "--no-mavlink", "--start-timeout", "60", timeout=90)
    took = time.monotonic() - t0
    assert second.returncode == 3, second.stderr
    assert "in use: another stack?" in second.stderr, second.stderr
    assert "stack up" not in second.stderr and "Traceback" not in second.stderr
    assert first.poll() is None  # the first stack goes on
    assert took < 10.0, f"{took:.1f} s"


def test_status_and_commands_are_quiet_between_commands(stack):
    cfg, *_ = stack
    status = gcs(cfg, "status")
    assert status.returncode == 0, status.stderr
    assert "nodes: sim=up fc=up recorder=up mavlink=down" in status.stdout, status.stdout
    assert "sim: WAITING" in status.stdout, status.stdout  # (the state, heard before it ends)
    assert "mavlink down: UDP" in status.stdout
    arm = gcs(cfg, "arm")
    assert arm.returncode == 0, arm.stderr
    time.sleep(4.0)  # past the fc's GCS heartbeat timeout (3 s): the link "lost" between commands
    hold = gcs(cfg, "hold")
    assert hold.returncode == 0, hold.stderr
    assert "GCS link back" not in hold.stderr, hold.stderr
    time.sleep(4.0)
    status = gcs(cfg, "status")
    assert "failsafes: none" in status.stdout and "gcs lost" not in status.stdout, status.stdout


def test_a_foreign_or_rotated_key_ring_is_named_with_what_to_do(stack, tmp_path):
    cfg, _, err = stack
    foreign = tmp_path / "foreign"  # the stack's config, another ring
    shutil.copytree(cfg, foreign, ignore=shutil.ignore_patterns("keys"))
    assert gcs(foreign, "keys", "create").returncode == 0
    out = gcs(foreign, "status", timeout=60)
    assert out.returncode == 3, out.stderr
    assert "key ring mismatch: tandem-fc on tcp/127.0.0.1:" in out.stderr, out.stderr
    assert "it presents a certificate this ring does not hold" in out.stderr
    assert "another key ring" in out.stderr and f"{foreign / 'keys'}" in out.stderr
    # the node's side saw it too (its TLS listener refused the probe's certificate): up says so
    deadline = time.monotonic() + 10
    while "tandem-fc refused a TLS link" not in err.read_text() and time.monotonic() < deadline:
        time.sleep(0.2)
    said = err.read_text()
    assert "tandem-fc refused a TLS link: its certificate is not signed by the key ring" in said
    assert f"{cfg / 'keys'}" in said and "BadSignature" in said and "open file limit" not in said
    rotated = tmp_path / "rotated"  # the stack's ring, the ground's certificate rotated since
    shutil.copytree(cfg, rotated)
    assert gcs(rotated, "keys", "rotate", "gcs").returncode == 0
    out = gcs(rotated, "arm", timeout=60)
    assert out.returncode == 3, out.stderr
    assert "it refuses this ring's tandem-255-190 certificate" in out.stderr, out.stderr
    assert "Restart the stack" in out.stderr


def test_goto_waits_for_arrival_and_says_when_interrupted(stack):
    cfg, *_ = stack
    assert gcs(cfg, "arm").returncode == 0
    t0 = time.monotonic()
    goto = gcs(cfg, "goto", "0.2", "0", "0.1")
    assert goto.returncode == 0, goto.stderr
    assert "reached [0.2, 0.0, 0.1]" in goto.stderr, goto.stderr
    assert time.monotonic() - t0 > 0.5
    status = gcs(cfg, "status").stdout
    assert "fc: mode HOLD, armed" in status, status
    far = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "goto", "-0.6", "0", "1.0", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_mode(cfg, "GOTO")
    assert gcs(cfg, "hold").returncode == 0  # someone else takes the vehicle mid-move
    _, err = far.communicate(timeout=120)
    assert far.returncode == 1 and "interrupted: the fc left GOTO for HOLD" in err, err


def _wait_mode(cfg: Path, mode: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while f"fc: mode {mode}" not in gcs(cfg, "status").stdout:
        assert time.monotonic() < deadline, f"the fc never showed mode {mode}"
        time.sleep(0.2)


def test_the_fc_killed_in_flight_is_named_by_fly_and_up_exits_3(stack):
    cfg, up, err = stack
    fc_pid = int(err.read_text().split("fc (pid ", 1)[1].split(")", 1)[0])
    fly = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "fly", "figure8", "--duration", "600", "--json"]
        + ["--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_mode(cfg, "MISSION", 120.0)
    finally:
        subprocess.run(["kill", "-9", str(fc_pid)], check=True)
    _, fly_err = fly.communicate(timeout=60)
    assert fly.returncode == 3 and "tandem-fc lost" in fly_err, fly_err
    assert up.wait(timeout=60) == 3
    said = err.read_text()
    assert "stack: node lost: tandem-fc exited -9 (SIGKILL)" in said, said
    assert "stack down" in said


def test_a_reader_that_leaves_early_costs_no_traceback():
    """``tandem-gcs report --json | head``: stdout's reader gone mid-output, exit 141, quiet."""
    script = (
        "import sys\nimport ground.cli as c\n"
        "def chatty(args):\n    for _ in range(100000):\n        print('x' * 100)\n    return 0\n"
        "c.cmd_status = chatty\nsys.exit(c.main(['status']))\n"
    )
    out = subprocess.run(
        ["bash", "-c", f'"{sys.executable}" -c "$0" | head -1 >/dev/null; exit ${{PIPESTATUS[0]}}']
        + [script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 141, out.stderr
    assert "Traceback" not in out.stderr and "BrokenPipeError" not in out.stderr, out.stderr


def test_port_offsets_move_every_endpoint_and_refuse_nonsense(monkeypatch):
    from messages import ports

    assert ports.shift("tcp/127.0.0.1:7471", 100) == "tcp/127.0.0.1:7571"
    assert ports.shift("tcp/[::1]:7471", 5) == "tcp/[::1]:7476"
    assert ports.shift("tcp/127.0.0.1:7471", 0) == "tcp/127.0.0.1:7471"
    with pytest.raises(ports.PortOffsetError, match="past 65535"):
        ports.shift("tcp/127.0.0.1:65000", 1000)
    monkeypatch.setenv(ports.PORT_OFFSET_ENV, "12")
    assert ports.port_offset() == 12 and ports.port_offset(3) == 3
    monkeypatch.setenv(ports.PORT_OFFSET_ENV, "x")
    with pytest.raises(ports.PortOffsetError, match="not a whole number"):
        ports.port_offset()
    env = ports.node_env(ROOT / "config", "simulator", 100)
    assert env is not None and env["TANDEM_BUS_LISTEN"] == "tcp/127.0.0.1:7571"
    assert "tcp/127.0.0.1:7572" in env["TANDEM_BUS_CONNECT"].split(",")


def _thread_cpus(up_stderr: str) -> dict[str, set[tuple[int, ...]]]:
    """The CPUs each node's threads may run on, per node of the ``stack up: sim (pid N), ...``
    line of ``up_stderr``."""
    line = next(x for x in up_stderr.splitlines() if x.startswith("stack up:"))
    out: dict[str, set[tuple[int, ...]]] = {}
    for node, pid in re.findall(r"(\w+) \(pid (\d+)\)", line):
        out[node] = set()
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
                out[node].add(tuple(sorted(os.sched_getaffinity(int(task.name)))))
    return out


def test_two_stacks_side_by_side_with_one_offset(tmp_path):
    """The same config directory, a second stack moved by --port-offset: both up, each heard
    by the commands given the same offset, a flight on the second completes."""
    from ground.preflight import taken_ports

    cfg = make_config_dir(tmp_path)
    procs, errs = [], []

    def up(extra: list[str]) -> None:
        errs.append(tmp_path / f"up{len(errs)}.err")
        procs.append(
            subprocess.Popen(
                [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--no-mavlink"]
                + ["--start-timeout", "120", *extra],
                cwd=tmp_path,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=open(errs[-1], "w"),  # noqa: SIM115 (closed with the process)
                env={k: v for k, v in os.environ.items() if k != LOOP_CPU_ENV},  # up's choice
            )
        )
        deadline = time.monotonic() + 150
        while "stack up" not in errs[-1].read_text():
            assert all(p.poll() is None for p in procs), [e.read_text() for e in errs]
            assert time.monotonic() < deadline, [e.read_text() for e in errs]
            time.sleep(0.5)

    try:
        up([])
        # the first offset from 37 whose moved ports are all free once the first stack is up
        # (the test's ports are free ports: their neighbours may be anyone's sockets)
        offset = next(str(n) for n in range(37, 300) if not taken_ports(cfg, False, offset=n)[0])
        up(["--port-offset", offset])
        for extra in ([], ["--port-offset", offset]):
            status = gcs(cfg, "status", *extra)
            assert "nodes: sim=up fc=up recorder=up" in status.stdout, status
        fly = gcs(cfg, "fly", "spiral", "--duration", "3", "--json", "--port-offset", offset)
        assert fly.returncode == 0, fly.stderr
        assert all(p.poll() is None for p in procs)
        # each lockstep loop (sim + fc, every thread) on a CPU of its own, the recorders free
        cpus = sorted(os.sched_getaffinity(0))
        loops = [_thread_cpus(e.read_text()) for e in errs]
        for loop in loops:
            assert loop["recorder"] == {tuple(cpus)}, loop  # not pinned
            assert loop["sim"] == loop["fc"] and len(loop["sim"]) == 1, loop  # one mask for all
        (first,), (second,) = loops[0]["sim"], loops[1]["sim"]
        if len(cpus) > 1:
            assert len(first) == len(second) == 1 and first != second, loops
        else:
            assert first == second == tuple(cpus)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_first_start_is_known_by_its_uncompiled_kernels(tmp_path):
    """up's first-start allowance: a kernel module with no numba cache index as new as it
    is uncompiled (in its __pycache__, or under NUMBA_CACHE_DIR); the sensor kernels count
    only for a flight on the sensors."""
    from ground import first_start

    src = tmp_path / "pkg" / "kernels.py"
    src.parent.mkdir()
    src.write_text("@njit(cache=True)\ndef f(): pass\n")
    assert first_start.uncompiled([src], cache_dir="") == [src]
    index = src.parent / "__pycache__" / "kernels.f-1.py311.nbi"
    index.parent.mkdir()
    index.write_text("")
    os.utime(src, (index.stat().st_mtime + 10,) * 2)  # the source changed since
    assert first_start.uncompiled([src], cache_dir="") == [src]
    os.utime(src, (index.stat().st_mtime - 10,) * 2)
    assert first_start.uncompiled([src], cache_dir="") == []
    assert first_start.uncompiled([src], cache_dir=str(tmp_path / "empty")) == [src]
    names = {f"{p.parent.name}/{p.name}" for p in first_start.kernel_sources(sensors=False)}
    assert {"flight/model_kernels.py", "sim/dynamics.py"} <= names
    assert not names & set(first_start.SENSOR_KERNELS)
    assert set(first_start.SENSOR_KERNELS) <= {
        f"{p.parent.name}/{p.name}" for p in first_start.kernel_sources(sensors=True)
    }


def test_a_hand_run_recorder_joins_the_moved_stack_or_says_its_port_is_taken(tmp_path):
    """`tandem-gcs record` takes TANDEM_PORT_OFFSET / --port-offset as every command does (it
    joined the unmoved ports, another stack's, before); its endpoint taken (a stack's own
    recorder listens there): exit 3 naming it, no traceback."""
    import socket

    from messages.config import load_bus_config

    cfg = make_config_dir(tmp_path)
    port = int(load_bus_config(cfg, node="recorder", env={}).listen[0].rsplit(":", 1)[1])
    with socket.socket() as taken:
        for offset in range(1, 200):  # the first moved port free here (free_ports' neighbours
            try:  # may be another test's)
                taken.bind(("127.0.0.1", port + offset))
                break
            except OSError:
                continue
        taken.listen()
        env = {k: v for k, v in os.environ.items() if not k.startswith("TANDEM_BUS_")}
        out = subprocess.run(
            [str(BIN / "tandem-gcs"), "record", "--config", str(cfg), "--no-file"]
            + ["--port-offset", str(offset)],
            capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path,
        )  # fmt: skip
    assert out.returncode == 3, out.stderr
    assert f"endpoint tcp/127.0.0.1:{port + offset} is in use" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
