"""Helpers for end-to-end tests: a private config dir on free ports, real processes, a bus tap."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from common.loop_cpu import StackLoopCpu
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import ensure_local_keyring, free_local_ports, load_bus_config

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
LOOP_NODES = ("tandem-sim", "tandem-fc")  # the lockstep loop's: one CPU per stack
_LOOP_CPUS: dict[Path, StackLoopCpu] = {}  # a stack's log directory -> its loop CPU


def set_sensors(cfg: Path, sensors: str) -> None:
    """Set timing.toml's top-level ``sensors`` in config directory ``cfg`` (not the presets')."""
    timing = cfg / "timing.toml"
    text, n = re.subn(
        r'(?m)^sensors = "\w+"(?= +# what tandem-fc flies on)', f'sensors = "{sensors}"',
        timing.read_text(),
    )  # fmt: skip
    assert n == 1, "timing.toml has no top-level sensors line"
    timing.write_text(text)


def make_config_dir(tmp: Path, sensors: str = "truth", **replacements) -> Path:
    """A copy of config/ whose bus endpoints use free ports; ``replacements`` maps
    ``"file.toml": [(regex, replacement), ...]`` for further edits (applied after
    ``sensors``). The copy has its own fresh key ring (``cfg/keys``, every node identity; a
    developer's ring is not copied).

    ``sensors``: timing.toml's ``sensors`` ("truth", as shipped, or "simulated": the sensor
    models through the fc's EKF, for the tests about them: test_sensor_flight,
    test_truth_withheld, test_sim_sensors)."""
    cfg = tmp / "config"
    shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
    set_sensors(cfg, sensors)
    bus = (cfg / "bus.toml").read_text()
    for role, port in zip(
        ("simulator", "flight", "ground", "recorder"), free_local_ports(4), strict=True
    ):
        bus, n = re.subn(
            rf'(?m)^{role} = "tcp/127\.0\.0\.1:\d+"', f'{role} = "tcp/127.0.0.1:{port}"', bus
        )
        assert n == 1, f"bus.toml has no [nodes] {role} endpoint"
    (cfg / "bus.toml").write_text(bus)
    recorder = cfg / "recorder.toml"  # recordings go under tmp, never into the project tree
    text, n = re.subn(
        r"(?m)^out_dir = .*$", f'out_dir = "{tmp / "recordings"}"', recorder.read_text()
    )
    assert n == 1, "recorder.toml has no out_dir"
    recorder.write_text(text)
    for name, edits in replacements.items():
        text = (cfg / name).read_text()
        for pattern, repl in edits:
            text, n = re.subn(pattern, repl, text, flags=re.M)
            assert n >= 1, f"{name}: {pattern!r} not found"
        (cfg / name).write_text(text)
    ensure_local_keyring(cfg, env={})
    return cfg


def gcs(cfg: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``tandem-gcs ARGS --config cfg`` to completion."""
    return subprocess.run(
        [str(BIN / "tandem-gcs"), *args, "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def summary_of(result: subprocess.CompletedProcess) -> dict:
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, (
        f"expected one JSON line on stdout, got {result.stdout!r}\n{result.stderr}"
    )
    return json.loads(lines[0])


class Node:
    """One node process (``tandem-sim ...`` / ``tandem-fc run ...``) with its log."""

    def __init__(self, name: str, argv: list[str], log_dir: Path):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "ab")  # noqa: SIM115
        environment = contextlib.nullcontext(None)  # this process's
        if argv[0] in LOOP_NODES:  # the stack's loop CPU, as ground.launcher gives it
            loop_cpu = _LOOP_CPUS.setdefault(log_dir, StackLoopCpu())
            environment = loop_cpu.environment(dict(os.environ))
        with environment as env:
            self.proc = subprocess.Popen(
                [str(BIN / argv[0]), *argv[1:]],
                stdout=self._log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
            )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        """Everything the node wrote, also after :meth:`stop`."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait ``timeout`` s for the exit code. A node still running then
        gets SIGABRT (its faulthandler writes every thread's stack to the log, printed here
        for the test's report; exit code -6), then SIGKILL."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGABRT)
            try:
                code = self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                code = self.proc.wait()
            print(
                f"{self.name} hung {timeout:g} s after {sig!r}; its log ends:\n"
                + self.log()[-6000:],
                file=sys.stderr,
            )
        self._log.close()
        return code


def wait_until(predicate, timeout: float = 30.0, poll_s: float = 0.02) -> bool:
    """Whether ``predicate()`` came true within ``timeout`` s (polled every ``poll_s``)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True


class Tap:
    """A bus session in the test that records every message it is sent, in arrival order."""

    def __init__(
        self,
        cfg: Path,
        names: list[str] | None = None,
        identity=keys.RECORDER,
        addressed: bool = False,
    ):
        """``identity`` (sysid, compid) it signs as: the recorder's (a listener) by default;
        a test that sends commands takes a ground station's, as the role table requires.
        ``addressed``: it records the frames addressed to ``identity`` (a test playing the
        fc or the simulator in the lockstep exchange), not the public ones."""
        self.bus = Bus(load_bus_config(cfg, node=None, env={}), Codec(*identity))
        self.messages: list = []
        self.bus.subscribe(names, lambda m, k: self.messages.append(m), addressed=addressed)

    def of(self, name: str) -> list:
        return [m for m in list(self.messages) if m.get_type() == name]

    def wait_for(self, predicate, timeout: float) -> bool:
        return wait_until(predicate, timeout, poll_s=0.05)

    def close(self) -> None:
        self.bus.close()


NODE_IDS = {"sim": keys.SIMULATOR, "fc": keys.FLIGHT_CONTROLLER, "recorder": keys.RECORDER}


def wait_heard(cfg: Path, nodes=("sim", "fc"), timeout: float = 60.0) -> bool:
    """True once every one of ``nodes`` (sim, fc, recorder) has sent a HEARTBEAT on ``cfg``'s
    bus, as ``tandem-gcs ping --node N`` waits for; one listener in this process hears them
    all at once (a ping per node is a Python process each, run one after the other)."""
    want = {tuple(NODE_IDS[n]) for n in nodes}
    tap = Tap(cfg, ["HEARTBEAT"])
    try:
        return tap.wait_for(
            lambda: want <= {(m.get_srcSystem(), m.get_srcComponent()) for m in list(tap.messages)},
            timeout,
        )
    finally:
        tap.close()


def stack_env() -> dict:
    env = dict(os.environ)
    env.pop("TANDEM_BUS_LISTEN", None)
    env.pop("TANDEM_BUS_CONNECT", None)
    return env
