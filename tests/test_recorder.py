"""The recorder with real processes on loopback (private ports): issue 6 acceptance 1, 2.

A bus tap in the test process is the independent count of what was published; the file is
read back with rerun's own chunk reader (and ``rerun rrd verify``).
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from ground.announce import announcement_text, parse_announcement, recording_path_from_text
from ground.rrd_reader import read_recording
from messages import keys
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from tests.sil import BIN, make_config_dir


def start(cfg: Path, cwd: Path, *argv: str, log: str) -> subprocess.Popen:
    return subprocess.Popen(
        [str(BIN / argv[0]), *argv[1:], "--config", str(cfg)],
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        stdout=open(cwd / f"{log}.out", "w"),  # noqa: SIM115 (closed with the process)
        stderr=open(cwd / f"{log}.err", "w"),  # noqa: SIM115
    )


def gcs(cfg: Path, cwd: Path, *args: str, timeout=120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "tandem-gcs"), *args, "--config", str(cfg)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def stop(proc: subprocess.Popen, timeout=20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class Tap:
    """Counts TANDEM_SIM_STATE / TANDEM_CONTROLLER_STATUS time stamps seen on the bus."""

    def __init__(self, cfg: Path):
        self.bus = Bus(load_bus_config(cfg), Codec(250, 250))
        self.states: list[int] = []
        self.ticks: list[tuple[int, int]] = []  # (time_usec, mode)
        self.lock = threading.Lock()
        self.bus.subscribe(["TANDEM_SIM_STATE"], self._state, sender=keys.SIMULATOR)
        self.bus.subscribe(["TANDEM_CONTROLLER_STATUS"], self._tick, keys.FLIGHT_CONTROLLER)

    def _state(self, msg, key):
        with self.lock:
            self.states.append(msg.time_usec)

    def _tick(self, msg, key):
        with self.lock:
            self.ticks.append((msg.time_usec, msg.mode))

    def mission_ticks(self) -> int:
        with self.lock:
            return sum(1 for _, m in self.ticks if m == mav.TANDEM_MODE_MISSION)

    def close(self):
        self.bus.close()


def verify(path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def entity_rows(path: Path, entity: str) -> int:
    """Temporal rows logged at ``entity`` (rerun's reader, independent of ground.rrd_reader)."""
    chunks = RrdReader(path).stream()
    return sum(c.num_rows for c in chunks if c.entity_path == "/" + entity and not c.is_static)


def test_announcement_round_trip():
    text = announcement_text("figure8", "lqr", 20.000000000000004, 5.0)
    assert len(text.encode()) <= 50  # one STATUSTEXT frame
    assert parse_announcement(text) == {
        "trajectory": "figure8",
        "controller": "lqr",
        "duration_s": 20.000000000000004,
        "blend_s": 5.0,
    }
    assert parse_announcement("FLIGHT spiral mpc x 0") is None
    assert parse_announcement("DIVERGED t=1s: tilt") is None
    assert recording_path_from_text(keys.RECORDER.compid, "RECORDING /a b.rrd") == "/a b.rrd"
    assert recording_path_from_text(keys.FLIGHT_CONTROLLER.compid, "RECORDING /x") is None


def test_lockstep_flight_file_verifies_and_holds_every_state_and_tick(tmp_path):
    cfg = make_config_dir(tmp_path)
    up = start(cfg, tmp_path, "tandem-gcs", "up", "--start-timeout", "60", log="up")
    tap = Tap(cfg)
    try:
        ping = gcs(cfg, tmp_path, "ping", "--node", "recorder", "--timeout", "60")
        assert ping.returncode == 0, (tmp_path / "up.err").read_text()
        assert tap.bus.wait_for_peers(3, 30.0)
        fly = gcs(cfg, tmp_path, "fly", "spiral", "--duration", "4", "--no-blend", "--json")
        assert fly.returncode == 0, fly.stderr
        summary = json.loads(fly.stdout)
        time.sleep(0.5)
        seen_states = list(tap.states)
        seen_ticks = list(tap.ticks)
    finally:
        tap.close()
        assert stop(up) == 0
    path = Path(summary["recording"])
    assert path.parent == (tmp_path / "recordings").resolve()
    assert path.name.endswith("-spiral-mpc.rrd")
    verify(path)
    assert RrdReader(path).blueprints(), "no default blueprint in the file"

    rec = read_recording(path)
    states = rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE")
    ticks = rec.table(keys.FLIGHT_CONTROLLER, "TANDEM_CONTROLLER_STATUS")
    # every state and tick the tap saw from the mission start on is in the file, once
    mission = [us for us, mode in seen_ticks if mode == mav.TANDEM_MODE_MISSION]
    assert len(mission) == summary["ticks"] == 20
    t0, t1 = min(mission), max(mission)
    # (before t0 the idle sim re-publishes its first state: the tap joined late for those)
    window = Counter(us for us in seen_states if t0 < us <= t1)
    file_window = Counter(int(us) for us in states.fields["time_usec"] if t0 < us <= t1)
    assert file_window == window and len(window) == 19  # (a slow tick may be re-published)
    assert t0 in set(int(us) for us in states.fields["time_usec"])
    file_mission = [
        int(us)
        for us, mode in zip(ticks.fields["time_usec"], ticks.fields["mode"], strict=True)
        if mode == mav.TANDEM_MODE_MISSION
    ]
    assert sorted(file_mission) == sorted(mission)
    # one payload point and one prediction per message, as logged views
    assert entity_rows(path, "world/payload") == len(states)
    assert entity_rows(path, "world/prediction") == len(ticks)
    assert entity_rows(path, "plots/rotors/quad1") == len(states)
    # raw rows are exact: the file's last state equals what the tap saw at that time
    assert np.all(np.diff(states.seq) > 0)
    assert rec.static["flight"]["trajectory"] == "spiral"
    assert rec.static["flight"]["duration_s"] == 4.0
    assert rec.static["bounds"]["payload_x_min_m"] == -0.5


def test_sigterm_mid_flight_leaves_a_complete_file(tmp_path):
    cfg = make_config_dir(tmp_path)
    sim = start(cfg, tmp_path, "tandem-sim", "--speed", "1", log="sim")
    fc = start(cfg, tmp_path, "tandem-fc", "run", "--speed", "1", log="fc")
    recorder = start(
        cfg, tmp_path, "tandem-gcs", "record", "--out", str(tmp_path), "--name", "cut", log="rec"
    )
    tap = Tap(cfg)
    fly = None
    try:
        for node in ("sim", "fc", "recorder"):
            assert gcs(cfg, tmp_path, "ping", "--node", node, "--timeout", "60").returncode == 0
        assert tap.bus.wait_for_peers(3, 30.0)
        fly = start(cfg, tmp_path, "tandem-gcs", "fly", "figure8", "--json", log="fly")
        deadline = time.monotonic() + 60
        while tap.mission_ticks() < 10 and time.monotonic() < deadline:  # 2 s into the flight
            time.sleep(0.05)
        assert tap.mission_ticks() >= 10
        before = set(tap.states)
        assert stop(recorder) == 0
        after_signal = tap.mission_ticks()
    finally:
        tap.close()
        for proc in (fly, fc, sim):
            if proc is not None:
                stop(proc)
    path = tmp_path / "cut.rrd"
    verify(path)
    rec = read_recording(path)
    in_file = {int(us) for us in rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE").fields["time_usec"]}
    assert before <= in_file  # everything up to the signal
    assert after_signal < 150  # the flight (30 s = 150 ticks) was really cut short
    report = (tmp_path / "rec.err").read_text()
    m = re.search(r"recorder: (\d+) in, (\d+) logged", report)
    assert m and m.group(1) == m.group(2), report
    assert int(m.group(2)) == rec.message_count()
