"""The recorder with real processes on loopback (private ports): issue 6 acceptance 1, 2.

A bus tap in the test process is the independent count of what was published; the file is
read back with rerun's own chunk reader (and ``rerun rrd verify``).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from common.rerun_exe import rerun_binary
from common.timing import load_timing
from ground.rrd_reader import read_recording
from messages import keys
from messages.announce import announcement_text, parse_announcement, recording_path_from_text
from messages.bus import Bus
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from recorder.config import load_recorder_config
from tests.sil import BIN, make_config_dir, wait_heard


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
        self.bus = Bus(load_bus_config(cfg), Codec(*keys.RECORDER))  # (a listener: never publishes)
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


def children(pid: int) -> list[tuple[str, int]]:
    """(console script name, pid) of the processes ``pid`` started (Linux /proc)."""
    found = []
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        found.append((next(Path(a.decode()).name for a in argv if b"tandem-" in a), int(child)))
    return found


def verify(path: Path) -> None:
    """``rerun rrd verify``: the executable itself (``python -m rerun`` runs the same one, after
    importing the whole Rerun SDK: seconds per call)."""
    out = subprocess.run(
        [rerun_binary(), "rrd", "verify", str(path)],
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
    assert recording_path_from_text(keys.RECORDER.compid, "RECORDING ") is None  # --no-file


def test_the_cli_shows_node_texts_by_name_and_not_the_announcements(capsys):
    from ground.texts import TextPrinter

    show = TextPrinter()
    show(keys.RECORDER.compid, 6, "RECORDING /a.rrd")
    show(keys.GROUND_STATION.compid, 6, announcement_text("spiral", "?", 3.0, 5.0))
    show(keys.FLIGHT_CONTROLLER.compid, 6, "fc: MISSION (armed)")
    assert capsys.readouterr().err.splitlines() == [
        "[recorder] RECORDING /a.rrd",
        "[fc] fc: MISSION (armed)",
    ]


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
    # a state per actuator period (the fc's inner loop; a slow step may be re-published)
    steps = round(load_timing(cfg).control_period_s * load_timing(cfg).actuator_rate_hz)
    assert file_window == window and len(window) == 19 * steps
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


def test_the_recorder_lowers_its_priority_by_its_config_and_the_nodes_do_not(tmp_path):
    """recorder.toml ``nice``: the recorder yields the CPU to the loops it records."""
    cfg = make_config_dir(tmp_path, **{"recorder.toml": [(r"^nice = \d+", "nice = 7")]})
    assert load_recorder_config(cfg).nice == 7
    up = start(cfg, tmp_path, "tandem-gcs", "up", "--start-timeout", "60", log="up")
    try:
        ping = gcs(cfg, tmp_path, "ping", "--node", "recorder", "--timeout", "60")
        assert ping.returncode == 0, (tmp_path / "up.err").read_text()
        nice = {name: os.getpriority(os.PRIO_PROCESS, pid) for name, pid in children(up.pid)}
    finally:
        assert stop(up) == 0
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    assert nice == {
        "tandem-sim": ours,
        "tandem-fc": ours,
        "tandem-mavlink": ours,
        "tandem-recorder": min(19, ours + 7),
    }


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
        assert wait_heard(cfg, ("sim", "fc", "recorder"), 60)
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


# ------------------------------------------------------------ issue 13: never lose a flight
def _state_message(k: int, seq_sys=(1, 25)):
    """A plausible TANDEM_SIM_STATE of tick k, packed (so it has a sender)."""
    s = float(np.sin(0.1 * k))
    msg = mav.MAVLink_tandem_sim_state_message(
        k * 200_000, k, [0.2, 0.7 + s, 0.7, 0.2, -0.7, 0.7], [0.0] * 6,
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], [0.0] * 6, [s, 0.0, 0.0], [0.0] * 3,
        [1.4, 1.4], 3, 1, [449.0 + k % 7] * 8,
    )  # fmt: skip
    msg.pack(mav.MAVLink(None, srcSystem=seq_sys[0], srcComponent=seq_sys[1]))
    return msg


def _static(cfg: Path) -> dict:
    from common.bounds import load_bounds
    from common.vehicle import load_vehicle

    return {"vehicle": load_vehicle(cfg), "bounds": load_bounds(cfg), "config_files": {}}


def test_batched_columns_read_back_exactly_across_batches(tmp_path):
    from recorder.config import load_recorder_config
    from recorder.views import FlightLog

    cfg = make_config_dir(tmp_path)
    path = tmp_path / "b.rrd"
    log = FlightLog(path, None, _static(cfg), load_recorder_config(cfg))
    text = mav.MAVLink_statustext_message(6, b"hello", 0, 0)
    text.pack(mav.MAVLink(None, srcSystem=255, srcComponent=190))
    sent = []
    for k in range(25):
        if k == 3:
            log.log(text, len(sent), 1000.0 + k)  # untimed message between states
            sent.append(text)
        msg = _state_message(k)
        log.log(msg, len(sent), 1000.0 + k)
        sent.append(msg)
        if k % 7 == 6:
            log.flush()  # batches of 7 states and a last partial one
    assert log.close("closed") == path
    assert not (tmp_path / "b.rrd.segments").exists()
    verify(path)
    rec = read_recording(path)
    states = rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE")
    assert len(states) == 25 and list(states.seq) == [
        i for i, m in enumerate(sent) if m is not text
    ]
    assert np.array_equal(states.fields["tick"], np.arange(25))
    assert states.fields["rotor_speed"].shape == (25, 8)
    assert np.allclose(states.fields["rotor_speed"][:, 0], [449.0 + k % 7 for k in range(25)])
    assert rec.table(keys.GROUND_STATION, "STATUSTEXT").fields["text"] == ["hello"]
    assert rec.static["recording"]["end"] == "closed"
    assert entity_rows(path, "world/payload") == 25
    assert entity_rows(path, "plots/rotors/quad1") == 25


def test_batch_decoding_gives_each_message_its_own_fields_for_the_whole_dialect():
    """The writer decodes a batch's payloads together (messages.columns.wire_columns): the
    values of every field equal the ones pymavlink decodes message by message, for every
    message of the dialect, off the bus (frames, trailing zeros dropped, signed) or made in
    this process (no frame); the raw AnyValues rows are those values as float64 / int64 /
    str."""
    import random

    from messages.columns import wire_columns
    from messages.signing import sign_frame
    from recorder.columns import raw_columns
    from tests.test_messages_codec import random_message, zero_message

    rng = random.Random(5)
    tx, rx = Codec(1, 25), Codec(1, 1)
    for cls in mav.mavlink_map.values():
        made = [random_message(cls, rng) for _ in range(4)] + [zero_message(cls)]
        received = [
            rx.decode(sign_frame(tx.encode(m), b"k" * 32, 1, 10**9 + i) if i % 2 else tx.encode(m))
            for i, m in enumerate(made)
        ]
        for msgs in (received, made):
            cols = wire_columns(msgs)
            assert list(cols) == list(cls.fieldnames), cls.msgname
            for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
                want = [getattr(m, name) for m in msgs]
                got = cols[name].tolist()
                if ftype == "char":
                    want = [w.encode() if isinstance(w, str) else w for w in want]
                    assert [g.split(b"\0", 1)[0] for g in got] == [
                        w.split(b"\0", 1)[0] for w in want
                    ], (cls.msgname, name)
                elif ftype == "float":
                    assert np.array_equal(np.float32(got), np.float32(want)), (cls.msgname, name)
                else:
                    assert got == want, (cls.msgname, name)
        columns = raw_columns(cls.msgname, wire_columns(received))
        assert len(columns) == len(cls.fieldnames)
    state = wire_columns([_state_message(3)])
    assert state["rotor_speed"].shape == (1, 8) and state["tick"].tolist() == [3]


def test_a_dead_recorders_flight_is_continued_when_recent_else_recovered(tmp_path):
    """kill -9 in flight: a restarted recorder continues the flight's folder (one file, one
    recording, the gap counted); a folder older than RESUME_WITHIN_S is recovered as cut."""
    from recorder.config import load_recorder_config
    from recorder.segments import (
        RESUME_WITHIN_S,
        last_written,
        recover_segments,
        resumable,
        segment_dir,
    )
    from recorder.views import FlightLog

    cfg = make_config_dir(tmp_path)
    rcfg, static, out = load_recorder_config(cfg), _static(cfg), tmp_path / "rec"
    out.mkdir()
    path = out / "20260101T000000.000000Z-spiral-mpc.rrd"
    log = FlightLog(path, None, static, rcfg)
    for k in range(100):
        log.log(_state_message(k), k, 1000.0 + 0.01 * k)
    log.flush()
    log.file._lock.close()  # the recorder dies: its lock with it
    seg = segment_dir(path)
    assert last_written(seg) == (pytest.approx(1000.99), 99)
    assert resumable(out, 1000.99 + RESUME_WITHIN_S + 1) is None  # too old: recovered
    assert resumable(out, 1002.0) == seg
    rid = (seg / "recording_id").read_text().strip()
    resumed = FlightLog(path, None, static, rcfg, resume_id=rid, seq_base=100)
    resumed.gap(last_written(seg)[0], 1002.5, 0)
    for k in range(100, 200):  # the restarted recorder counts its messages from 0
        resumed.log(_state_message(k), k - 100, 1002.5 + 0.01 * (k - 100))
    assert resumed.close("closed") == path and not seg.exists()
    verify(path)
    rec = read_recording(path)
    ticks = rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE").fields["tick"]
    assert sorted(int(t) for t in ticks) == list(range(200))  # both recorders' rows, one file
    assert rec.static["recording"]["gaps"] == 1
    assert rec.static["recording"]["gap_s"] == pytest.approx(1.51)
    cut = out / "20260101T000100.000000Z-line-mpc.rrd"  # a recorder dead long ago
    old = FlightLog(cut, None, static, rcfg)
    old.log(_state_message(0), 0, 1.0)
    old.flush()
    old.file._lock.close()
    assert recover_segments(out) == [cut]
    assert read_recording(cut).static["recording"]["end"] == "recovered"


def test_sigterm_with_a_full_backlog_stops_at_the_drain_deadline(tmp_path):
    """50,000 queued states (~0.5 s of writing on this machine), stop_drain_s 0.1: the writer
    stops draining at the deadline, counts the rest as dropped (in = logged + dropped), and
    the file still verifies."""
    from recorder.config import load_recorder_config
    from recorder.node import Recorder

    cfg = make_config_dir(
        tmp_path, **{"recorder.toml": [(r"^stop_drain_s = .*$", "stop_drain_s = 0.1")]}
    )
    bus = Bus(load_bus_config(cfg, node="recorder"), Codec(*keys.RECORDER))
    try:
        recorder = Recorder(bus, _static(cfg), load_recorder_config(cfg), tmp_path, name="big")
        recorder.start()
        msgs = [_state_message(k) for k in range(500)]
        for i in range(50_000):
            recorder.on_message(msgs[i % 500], None)
        recorder.stop()  # stop before the writer ran: everything is backlog
        writer = threading.Thread(target=recorder.run)
        writer.start()
        writer.join(60.0)
        assert not writer.is_alive()
    finally:
        bus.close()
    assert recorder.count_in == 50_000
    assert recorder.drops["stop_deadline"] > 0  # the drain was cut, not run to the end
    assert recorder.count_logged + recorder.drops["stop_deadline"] == recorder.count_in
    verify(tmp_path / "big.rrd")
    rec = read_recording(tmp_path / "big.rrd")
    assert rec.message_count() == recorder.count_logged
    assert rec.static["recording"]["end"] == "recorder_stop"


def test_a_live_viewer_gone_at_the_stop_does_not_cost_the_file(tmp_path):
    """`up --viewer` stopped or killed: the viewer ends with the recorder, whose last flush to
    it fails. The file is closed and merged all the same, holding every message."""
    from recorder.config import load_recorder_config
    from recorder.node import Recorder

    cfg = make_config_dir(tmp_path)
    with socket.socket() as s:  # a port nothing serves: the viewer is gone
        s.bind(("127.0.0.1", 0))
        url = f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy"
    bus = Bus(load_bus_config(cfg, node="recorder"), Codec(*keys.RECORDER))
    try:
        recorder = Recorder(
            bus, _static(cfg), load_recorder_config(cfg), tmp_path, name="live", connect_url=url
        )
        recorder.start()
        writer = threading.Thread(target=recorder.run)
        writer.start()
        for k in range(300):
            recorder.on_message(_state_message(k), None)
        recorder.stop()
        writer.join(60.0)
        assert not writer.is_alive()
    finally:
        bus.close()
    verify(tmp_path / "live.rrd")
    assert not list(tmp_path.glob("*.segments"))  # merged, nothing left to recover
    assert read_recording(tmp_path / "live.rrd").message_count() == recorder.count_logged == 300


def test_a_restart_numbers_its_messages_after_every_row_a_dead_recorder_left(tmp_path):
    """The kill -9 flake (issue 27): rerun may write a batch's rows to disk before the writer
    notes them; a recorder killed in between left rows past its note, and its restarted copy,
    numbering from the note, gave msg_seq values twice ("column ... does not cover the rows of
    its entity" at read). The note now holds the batch's last msg_seq before its rows go out."""
    from recorder.config import load_recorder_config
    from recorder.segments import last_written, segment_dir
    from recorder.views import FlightLog

    cfg = make_config_dir(tmp_path)
    rcfg, static = load_recorder_config(cfg), _static(cfg)
    path = tmp_path / "rec" / "20260101T000000.000000Z-spiral-mpc.rrd"
    path.parent.mkdir()
    log = FlightLog(path, None, static, rcfg)
    for k in range(100):
        log.log(_state_message(k), k, 1000.0 + 0.01 * k)
    log.flush()
    assert log.file is not None
    file = log.file
    for k in range(100, 150):
        log.log(_state_message(k), k, 1000.0 + 0.01 * k)
    # the second batch's rows reach the disk; the recorder dies before it notes them
    file.tick = lambda last=None: file.rec.flush(timeout_sec=5.0)  # type: ignore[method-assign]
    log.flush()
    file._lock.close()
    seg = segment_dir(path)
    wall, seq = last_written(seg)
    assert wall == pytest.approx(1000.99)  # the gap counts from what was surely flushed
    assert seq == 149  # and the numbering goes on after every row on disk
    rid = (seg / "recording_id").read_text().strip()
    resumed = FlightLog(path, None, static, rcfg, resume_id=rid, seq_base=seq + 1)
    for k in range(150, 200):  # the restarted recorder counts its messages from 0
        resumed.log(_state_message(k), k - 150, 1003.0 + 0.01 * (k - 150))
    assert resumed.close("closed") == path
    ticks = read_recording(path).table(keys.SIMULATOR, "TANDEM_SIM_STATE").fields["tick"]
    assert sorted(int(t) for t in ticks) == list(range(200))


def test_kill9_loses_at_most_the_last_second_and_the_restart_continues_the_file(tmp_path):
    cfg = make_config_dir(tmp_path)
    out = tmp_path / "rec"
    sim = start(cfg, tmp_path, "tandem-sim", "--mode", "realtime", log="sim")  # 50 Hz states
    fc = start(cfg, tmp_path, "tandem-fc", "run", "--mode", "realtime", log="fc")
    recorder = start(cfg, tmp_path, "tandem-gcs", "record", "--out", str(out), log="rec")
    tap = Tap(cfg)
    arrivals: list[tuple[float, int]] = []  # (wall s, state time_usec) as the tap saw them
    tap.bus.subscribe(
        ["TANDEM_SIM_STATE"],
        lambda m, k: arrivals.append((time.monotonic(), m.time_usec)),
        sender=keys.SIMULATOR,
    )
    fly = restarted = None
    try:
        assert wait_heard(cfg, ("sim", "fc", "recorder"), 60)
        fly = start(cfg, tmp_path, "tandem-gcs", "fly", "figure8", "--json", log="fly")
        deadline = time.monotonic() + 60
        while tap.mission_ticks() < 20 and time.monotonic() < deadline:  # 4 s into the flight
            time.sleep(0.05)
        recorder.kill()
        killed_at = time.monotonic()
        recorder.wait()
        time.sleep(0.3)
        seg_dirs = list(out.glob("*.segments"))
        assert len(seg_dirs) == 1 and seg_dirs[0].name.endswith("-figure8-mpc.rrd.segments")
        segments = sorted(seg_dirs[0].glob("*.rrd"))
        assert len(segments) >= 3
        for seg in segments[:-1]:  # every closed segment is a complete file
            verify(seg)
        restarted = start(cfg, tmp_path, "tandem-gcs", "record", "--out", str(out), log="rec2")
        assert gcs(cfg, tmp_path, "ping", "--node", "recorder", "--timeout", "60").returncode == 0
        heard_again = time.monotonic()
        time.sleep(1.5)  # the restarted recorder writes on into the same file
    finally:
        tap.close()
        for proc in (fly, restarted, fc, sim):
            if proc is not None:
                stop(proc)
    path = seg_dirs[0].with_name(seg_dirs[0].name.removesuffix(".segments"))
    assert not seg_dirs[0].exists()
    verify(path)
    rec = read_recording(path)
    assert rec.static["recording"]["end"] in ("closed", "recorder_stop")  # not cut: continued
    assert rec.static["recording"]["gaps"] == 1
    # the gap: the last flush's batch before the kill and the restart, nothing more
    assert rec.static["recording"]["gap_s"] <= heard_again - killed_at + 1.0
    assert rec.static["flight"]["trajectory"] == "figure8"
    in_file = {int(us) for us in rec.table(keys.SIMULATOR, "TANDEM_SIM_STATE").fields["time_usec"]}
    older = {us for wall, us in arrivals if wall <= killed_at - 1.0}
    assert len(older) > 100 and older <= in_file  # all but the last second survived
    later = {us for wall, us in arrivals if heard_again + 0.5 <= wall <= heard_again + 1.0}
    assert later and later <= in_file  # and the restarted recorder's part is in the same file
    assert f"resumed {path}" in (tmp_path / "rec2.err").read_text()


def test_write_error_makes_the_recorder_unhealthy(tmp_path):
    cfg = make_config_dir(tmp_path)
    blocked = tmp_path / "not-a-dir"
    blocked.write_text("a file where the output folder should be")
    at_start = subprocess.run(
        [str(BIN / "tandem-gcs"), "record", "--out", str(blocked), "--config", str(cfg)],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert at_start.returncode == 4 and str(blocked) in at_start.stderr

    out = tmp_path / "rec"
    tap = Tap(cfg)
    texts: list[tuple[int, str]] = []
    tap.bus.subscribe(
        ["STATUSTEXT"],
        lambda m, k: texts.append((m.severity, str(m.text).split("\0")[0])),
        sender=keys.RECORDER,
    )
    recorder = start(
        cfg, tmp_path, "tandem-gcs", "record", "--out", str(out), "--name", "w", log="rec"
    )
    try:
        assert gcs(cfg, tmp_path, "ping", "--node", "recorder", "--timeout", "60").returncode == 0
        assert tap.bus.wait_for_peers(1, 30.0)  # the tap hears the recorder before it fails
        seg_dir = out / "w.rrd.segments"
        import shutil

        shutil.rmtree(seg_dir)
        seg_dir.write_text("the segments folder is gone: the next segment cannot be written")
        code = recorder.wait(timeout=30)
        assert code == 4
        assert gcs(cfg, tmp_path, "ping", "--node", "recorder", "--timeout", "2").returncode == 3
    finally:
        tap.close()
        stop(recorder)
    assert any(sev == mav.MAV_SEVERITY_CRITICAL and "write error" in t for sev, t in texts), texts
    assert "write error" in (tmp_path / "rec.err").read_text()


def test_the_reader_and_the_recorder_agree_on_the_segment_folder_suffix():
    from ground import rrd_reader
    from recorder import segments

    assert rrd_reader.SEGMENTS_SUFFIX == segments.SEGMENTS_SUFFIX
