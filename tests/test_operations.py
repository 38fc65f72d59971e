"""Operations on real processes (issue 13): a shared ``tandem-gcs up --viewer`` stack (lockstep,
private ports) flown, landed, refused, interrupted, its recorder killed and restarted; a
vehicle file that cannot trim at start; the ESC timeout of a real-time simulator whose
flight controller is killed.
"""

from __future__ import annotations

import glob
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ground.rrd_reader import read_recording
from messages import keys
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from recorder.views import TAUT_COLOR
from tests.sil import BIN, Node, Tap, gcs, make_config_dir, summary_of


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer_pids(port: int) -> list[int]:
    """Processes whose command line serves Rerun's web viewer on ``port``."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:  # not a process, or gone meanwhile
            continue
        if b"--web-viewer-port" in argv and str(port).encode() in argv:
            pids.append(int(proc.name))
    return pids


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """(config dir, up process, its stderr path, the web viewer's port). Its teardown checks
    that stopping `up` leaves no viewer behind."""
    tmp = tmp_path_factory.mktemp("ops")
    cfg = make_config_dir(tmp)
    port = free_port()
    while port + 1 > 65535:
        port = free_port()
    err = tmp / "up.err"
    up = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--no-mavlink", "--viewer"]
        + ["--viewer-port", str(port), "--start-timeout", "90"],
        cwd=tmp,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=open(err, "w"),  # noqa: SIM115 (closed with the process)
    )
    try:
        deadline = time.monotonic() + 150
        while "stack up" not in err.read_text():  # (the pids the tests kill)
            assert up.poll() is None and time.monotonic() < deadline, err.read_text()
            time.sleep(0.5)
        yield cfg, up, err, port
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            up.kill()
        assert viewer_pids(port) == [], "the stack's Rerun viewer outlived `up`"
        down = re.search(r"^stack down: .*$", err.read_text(), re.M)
        assert down and "exit -9" not in down.group(0), err.read_text()  # a clean stop


def test_version():
    out = subprocess.run(
        [str(BIN / "tandem-gcs"), "--version"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and re.fullmatch(r"tandem-gcs \d+\.\d+\.\d+\S*\n", out.stdout)


def test_up_refuses_a_vehicle_that_cannot_trim_before_starting_and_exits_2(tmp_path):
    cfg = make_config_dir(
        tmp_path, **{"vehicle.toml": [(r"^rotor_speed_max = .*$", "rotor_speed_max = 300.0")]}
    )
    up = gcs(cfg, "up", "--no-mavlink", "--start-timeout", "120", timeout=180)
    assert up.returncode == 2, up.stderr
    # vehicle.toml's own loader refuses it: up's config check, before any node starts (issue 26)
    assert "tandem-gcs: config error: " in up.stderr and "stack up" not in up.stderr
    assert "vehicle.toml" in up.stderr and "rotor_speed_max = 300 rad/s cannot trim" in up.stderr


def cables_shown(png: bytes) -> int:
    """Pixels of the scene view (the layout's top left) in the taut-cable colour: only a
    recording with the flight's states draws cables (the static scene has none)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    h, w, _ = rgb.shape
    scene = rgb[: int(h * 0.6), int(w * 0.12) : int(w * 0.5)]
    return int((np.abs(scene - TAUT_COLOR).max(axis=2) <= 12).sum())


def test_the_live_viewer_shows_the_flight_in_a_browser_and_status_lists_drops(stack):
    """The URL `up --viewer` prints, opened in headless Chromium (Debian's, driven by
    Playwright) before the first flight: no cable drawn; after a short flight its screen shows
    the flight's cables (the live recording it opened on holds the flight, not an empty one)."""
    from playwright.sync_api import sync_playwright

    cfg, _, err, _ = stack
    url = re.search(r"^viewer: (http://\S+)", err.read_text(), re.M).group(1)
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (.ci/run installs it: .ci/browser-setup.sh)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            time.sleep(3.0)  # the viewer's first frames
            assert cables_shown(page.screenshot()) == 0  # nothing flown yet: nothing drawn
            fly = gcs(cfg, "fly", "spiral", "--duration", "3", "--no-blend")
            assert fly.returncode == 0, fly.stderr
            deadline, shown = time.monotonic() + 60, 0
            while shown < 200 and time.monotonic() < deadline:
                time.sleep(1.0)
                shot = page.screenshot()
                shown = cables_shown(shot)
            (cfg.parent / "viewer.png").write_bytes(shot)
            assert shown >= 200, f"no flight in the viewer: see {cfg.parent / 'viewer.png'}"
        finally:
            browser.close()
    status = gcs(cfg, "status")
    assert status.returncode == 0, status.stderr
    assert re.search(r"^drops: ", status.stdout, re.M)


def test_a_ping_in_the_nodes_environment_listens_nowhere(stack):
    """A compose healthcheck runs in its node's container, whose TANDEM_BUS_LISTEN is the node's
    own port (taken by the node): the ping must not try to listen there."""
    cfg = stack[0]
    (own,) = load_bus_config(cfg, node="recorder").listen
    env = {**os.environ, "TANDEM_BUS_LISTEN": own}
    ping = subprocess.run(
        [str(BIN / "tandem-gcs"), "ping", "--node", "recorder", "--as", "recorder"]
        + ["--timeout", "60", "--config", str(cfg)],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    assert ping.returncode == 0, ping.stderr


def test_inputs_that_cannot_fly_are_refused_before_anything_is_sent(stack, tmp_path):
    cfg, *_ = stack
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"t,x,y,z\n0,0,0,0\n1,\xff,0,0\n")
    far = tmp_path / "far.csv"
    far.write_text("t,x,y,z\n0,0,0,0\n10,1000,0,0\n")
    for args, said in (
        (("goto", "100", "0", "0"), "outside the geofence"),
        (("goto", "0", "0", "-100"), "outside the geofence"),
        (("goto", "1e39", "0", "0"), "does not fit the wire"),
        (("fly", "spiral", "--duration", "7000"), "--duration 7000 s needs"),
        (("fly", "spiral", "--duration", "1e9"), "at most 65535"),
        (("fly", "line", "1e9", "0", "0"), "the line's end"),
        (("fly", "csv", str(bad)), "not UTF-8"),
        (("fly", "csv", str(far)), "outside the geofence"),
    ):
        out = gcs(cfg, *args)
        assert out.returncode == 2 and said in out.stderr, (args, out.stderr)
        assert "Traceback" not in out.stderr


def test_a_flight_cut_short_is_interrupted_then_land_parks(stack):
    cfg, *_ = stack
    fly = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "fly", "figure8", "--duration", "600", "--json"]
        + ["--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    tap = Tap(cfg, ["TANDEM_CONTROLLER_STATUS"])
    try:
        assert tap.wait_for(
            lambda: (
                sum(m.mode == mav.TANDEM_MODE_MISSION for m in tap.of("TANDEM_CONTROLLER_STATUS"))
                >= 10
            ),
            120,
        )
    finally:
        tap.close()
    assert gcs(cfg, "hold").returncode == 0  # someone else takes the vehicle mid-flight
    out, err = fly.communicate(timeout=120)
    summary = summary_of(subprocess.CompletedProcess([], fly.returncode, out, err))
    assert fly.returncode == 1 and summary["result"] == "interrupted", err
    assert "mission not finished" in summary["reason"]
    status = gcs(cfg, "status").stdout  # armed, holding: the controller's line names failsafes
    assert re.search(r"failsafes: (none|[a-z ,]+)$", status, re.M) and "0x" not in status, status
    land = gcs(cfg, "land", "--land-timeout", "120", timeout=180)
    assert land.returncode == 0, land.stderr
    status = gcs(cfg, "status").stdout
    assert "fc: mode STANDBY, disarmed" in status and "sim: WAITING, t = 0.0 s" in status


def test_a_recorder_killed_in_flight_is_restarted_and_the_flight_completes(stack):
    cfg, up, err, _ = stack
    pid = int(re.search(r"recorder \(pid (\d+)\)", err.read_text()).group(1))
    fly = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "fly", "spiral", "--duration", "6", "--no-blend", "--json"]
        + ["--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    written = cfg.parent / "recordings" / "*-spiral-mpc.rrd.segments" / "written"
    deadline = time.monotonic() + 60
    while not glob.glob(str(written)):  # the recorder has the flight's file and flushed it
        assert fly.poll() is None and time.monotonic() < deadline, fly.communicate()
        time.sleep(0.1)
    subprocess.run(["kill", "-9", str(pid)], check=True)
    out, stderr = fly.communicate(timeout=180)
    assert fly.returncode == 0, stderr
    summary = summary_of(subprocess.CompletedProcess([], 0, out, stderr))
    assert summary["result"] == "completed"
    deadline = time.monotonic() + 60
    while "recorder restarted" not in err.read_text() and time.monotonic() < deadline:
        time.sleep(0.5)
    said = err.read_text()
    assert re.search(r"recorder exited -9 .*restarting in", said) and "recorder restarted" in said
    assert up.poll() is None  # the stack goes on
    assert gcs(cfg, "ping", "--node", "recorder", "--timeout", "60").returncode == 0
    path = Path(summary["recording"])  # the flight is one file, continued by the restarted one
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    rec = read_recording(path)
    assert rec.static["recording"]["end"] == "closed" and rec.static["recording"]["gaps"] == 1
    modes = rec.table(keys.FLIGHT_CONTROLLER, "TANDEM_CONTROLLER_STATUS").fields["mode"]
    assert int(modes[-1]) != mav.TANDEM_MODE_MISSION  # it holds the mission's end too


def test_a_stalled_fc_holds_the_mission_and_a_lost_one_stops_the_rotors_as_escs_do(tmp_path):
    """Real time. A fc stopped for 0.3 s (a starved CPU) answers with a state that old: past
    its 0.15 s limit the DEADLINE failsafe holds the mission and the flight reads interrupted,
    exit 1. A fc killed for good: the simulator's ESC timeout stops the rotors."""
    limit = [(r"^realtime_max_state_age_s = .*$", "realtime_max_state_age_s = 0.15")]
    cfg = make_config_dir(tmp_path, **{"fc.toml": limit})
    sim = Node("sim", ["tandem-sim", "--config", str(cfg), "--mode", "realtime"], tmp_path)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg), "--mode", "realtime"], tmp_path)
    tap = Tap(cfg, ["STATUSTEXT", "TANDEM_SIM_STATE", "TANDEM_CONTROLLER_STATUS"])

    def said(text: str) -> bool:
        return any(text in str(m.text) for m in tap.of("STATUSTEXT"))

    try:
        for node in ("sim", "fc"):
            assert gcs(cfg, "ping", "--node", node, "--timeout", "120").returncode == 0
        fly = subprocess.Popen(
            [str(BIN / "tandem-gcs"), "fly", "spiral", "--duration", "8", "--json",
             "--config", str(cfg)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        armed = tap.wait_for(lambda: said("fc: MISSION (armed)"), 60)
        assert armed, (fc.log(), fly.communicate() if fly.poll() is not None else "fly runs")
        time.sleep(0.3)  # blending in from hover: held rotors for ~0.5 s are safe there
        fc.proc.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        fc.proc.send_signal(signal.SIGCONT)
        out, err = fly.communicate(timeout=60)
        texts = [str(t.text) for t in tap.of("STATUSTEXT")]
        assert fly.returncode == 1, (out, err, texts)
        assert out.strip(), (err, texts)
        summary = json.loads(out)
        assert summary["result"] == "interrupted", (summary, texts)
        assert "mode changed" in summary["reason"]
        ages = [
            float(m.group(1))
            for t in tap.of("STATUSTEXT")
            if (m := re.match(r"fc: state ([\d.]+) s old \(limit 0.15 s\): HOLD", str(t.text)))
        ]
        assert len(ages) == 1 and 0.2 <= ages[0] < 0.8, texts  # the stall, measured
        assert tap.wait_for(lambda: said("fc: states on time again"), 5)

        def deadline_bits():
            return [
                m.failsafe & mav.TANDEM_FAILSAFE_DEADLINE
                for m in tap.of("TANDEM_CONTROLLER_STATUS")
            ]

        assert any(deadline_bits())  # raised on the wire ...
        assert tap.wait_for(lambda: deadline_bits()[-1] == 0, 3)  # ... and cleared
        # from a fresh start (reset parks the vehicle, a divergence after the stall included)
        assert gcs(cfg, "reset").returncode == 0
        for _ in range(80):  # until the fc has heard the parked (WAITING) state (<= 20 s)
            if (armed := gcs(cfg, "arm")).returncode == 0:
                break
            time.sleep(0.25)
        assert armed.returncode == 0, armed.stderr
        tap.messages.clear()
        assert tap.wait_for(
            lambda: any(
                m.sim_status == mav.TANDEM_SIM_STATUS_RUNNING for m in tap.of("TANDEM_SIM_STATE")
            ),
            60,
        )
        fc.stop(signal.SIGKILL)
        assert tap.wait_for(
            lambda: any(
                "ESC timeout" in str(m.text) and m.get_srcComponent() == keys.SIMULATOR.compid
                for m in tap.of("STATUSTEXT")
            ),
            30,
        ), sim.log()
        time.sleep(0.5)
        last = tap.of("TANDEM_SIM_STATE")[-1]
        assert max(last.rotor_speed) < 50.0  # the rotors spin down (motor lag), never held
    finally:
        tap.close()
        fc.stop()
        sim.stop()


def test_the_fc_checks_again_what_a_client_uploads(stack):
    import numpy as np

    from ground.flight import Session
    from messages.mission import encode_waypoints

    cfg, *_ = stack
    times = np.array([0.0, 5.0])
    far = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]])  # past the geofence: never the CLI's
    with Session(cfg) as s:
        s.require_fc(60)
        items = encode_waypoints(times, far, np.zeros((2, 3)), *keys.FLIGHT_CONTROLLER)
        assert s.link.upload_mission(items) == mav.MAV_MISSION_DENIED
        near = encode_waypoints(times, far / 100, np.zeros((2, 3)), *keys.FLIGHT_CONTROLLER)
        assert s.link.upload_mission(near) == mav.MAV_MISSION_ACCEPTED
