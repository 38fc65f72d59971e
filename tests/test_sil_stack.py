"""The SIL stack end to end: real tandem-sim / tandem-fc / tandem-gcs processes, real Zenoh
on loopback (private ports per test), real MAVLink frames (issue 5 acceptance)."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from common.timing import load_timing
from flight.config import load_controller_config
from messages import keys
from messages.dialect import mavlink as mav
from tests.sil import BIN, Node, Tap, gcs, make_config_dir, summary_of, wait_heard

pytestmark = pytest.mark.slow


@pytest.fixture
def cfg(tmp_path):
    return make_config_dir(tmp_path)


def start_nodes(cfg, log_dir, sim_args=(), fc_args=()):
    sim = Node("sim", ["tandem-sim", "--config", str(cfg), *sim_args], log_dir)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg), *fc_args], log_dir)
    assert wait_heard(cfg, ("sim", "fc"), 60), f"not heard:\n{sim.log()}\n{fc.log()}"
    return sim, fc


def test_demo_flies_the_paper_spiral_from_the_step_start(demo_flight):
    """`tandem-gcs demo --json` (tests/conftest.py: the one demo flight, also the recording
    tests/test_report.py reports on)."""
    result = demo_flight.result
    assert result.returncode == 0, result.stderr
    s = summary_of(result)
    assert s["result"] == "completed" and s["controller"] == "mpc"
    assert s["ticks"] == 150 and s["sim_s"] == pytest.approx(29.8)
    assert s["rmse_clipped_last10_m"] <= 0.01
    assert s["max_violation"]["x_m"] <= 0.005
    assert 0.0 <= s["rotor_min_rad_s"] and s["rotor_max_rad_s"] <= 700.0
    # the MPC's plans change by <= 100 rad/s per tick; the inner loop adds <= its correction
    # bound to each, so tick-to-tick rotor speeds change by at most 100 + 2 x that
    inner = load_controller_config().inner_loop.max_correction_rad_s
    assert s["rotor_step_max_rad_s"] <= 100.0 + 2 * inner + 1e-3
    # the step start really was a step: the raw RMSE includes the 1 m jump
    assert s["rmse_m"] > 0.1


def test_lqr_diverges_and_every_process_survives(cfg, tmp_path):
    up = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "up", "--config", str(cfg), "--log-dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0
        fly = gcs(cfg, "fly", "spiral", "--no-blend", "--controller", "lqr", "--json")
        assert fly.returncode == 1, fly.stderr
        s = summary_of(fly)
        assert s["result"] == "diverged" and s["controller"] == "lqr"
        assert 0.0 < s["diverged_at_s"] < 2.0
        assert s["reason"] and ("tilt" in s["reason"] or "beta" in s["reason"])
        status = gcs(cfg, "status")
        assert status.returncode == 0, status.stderr
        assert "sim=up fc=up" in status.stdout and "DIVERGED" in status.stdout
        again = gcs(cfg, "fly", "spiral", "--json")  # the vehicle refuses: exit 1, not usage (2)
        assert again.returncode == 1 and "reports a diverged flight" in again.stderr
        assert up.poll() is None
    finally:
        up.send_signal(signal.SIGTERM)
        _, err = up.communicate(timeout=30)
    assert up.returncode == 0, err
    assert "stack down: sim exit 0, fc exit 0" in err
    leftovers = subprocess.run(["pgrep", "-f", str(cfg)], capture_output=True, text=True)
    assert leftovers.stdout.strip() == "", "orphaned node processes"


def test_a_mission_from_an_idle_paced_hold_starts_at_once(tmp_path):
    """Lockstep holds at the idle pace (here 4 s of wall per 0.2 s tick) until a mission
    runs; the mission must not wait out the idle tick it was started in. ``fly`` starts
    within ~1.5 s of the state it first hears, so a sim that sleeps out the idle tick puts
    >= 2.5 s between the start command and the first MISSION tick. The mission is short (a
    1 s line: 0.4 s of wall at 2.5x, a loaded machine's lockstep) so that its own wall time
    stays far from the bound whatever the load (a 4 s one took > 1.5 s at load 8)."""
    cfg = make_config_dir(
        tmp_path,
        **{"timing.toml": [(r"(?m)^idle_speed_factor = [0-9.]+", "idle_speed_factor = 0.05")]},
    )
    sim, fc = start_nodes(cfg, tmp_path)
    try:
        assert gcs(cfg, "arm").returncode == 0
        fly = gcs(cfg, "fly", "line", "0", "0", "0.1", "--speed", "0.1", "--json")
        assert fly.returncode == 0, fly.stderr
        s = summary_of(fly)
        assert s["result"] == "completed", s
        assert s["wall_s"] < 1.5, f"the mission waited for the idle pace: {s['wall_s']:.2f} s"
    finally:
        fc.stop()  # first: an fc left armed beside a stopped sim would rightly lose its state
        sim.stop()
    # a 4 s idle tick is the pace, not a lost simulator (the fc's timeout allows for it)
    assert "no state for" not in fc.log(), fc.log()


def test_a_slow_motion_lockstep_flight_is_paced_and_a_lost_sim_is_still_noticed(tmp_path):
    """--speed 0.25 on both nodes: each 0.2 s tick takes 0.8 s of wall, the flight completes,
    and the fc does not take the pace for a lost state stream (no STATE_LOST, whose text
    once came every tick: its timeout was 2 ticks of 0.2 s of wall whatever the pace). In
    the armed hold after it (the idle pace, real time) a frozen simulator is STATE_LOST
    after 2 ticks of 0.2 s, not of the mission's 0.8 s."""
    cfg = make_config_dir(tmp_path)
    sim, fc = start_nodes(cfg, tmp_path, ["--speed", "0.25"], ["--speed", "0.25"])
    try:
        fly = gcs(cfg, "fly", "spiral", "--no-blend", "--duration", "1.6", "--json")
        assert fly.returncode == 0, fly.stderr
        s = summary_of(fly)
        assert s["result"] == "completed", s
        assert s["wall_s"] >= 0.8 * s["sim_s"] / 0.25, s  # paced at a quarter of real time
        assert "no state for" not in fc.log(), fc.log()
        sim.proc.send_signal(signal.SIGSTOP)
        try:
            deadline = time.monotonic() + 5.0
            while "no state for" not in fc.log() and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            sim.proc.send_signal(signal.SIGCONT)
        lost = re.search(r"no state for ([0-9.]+)s", fc.log())
        assert lost is not None, fc.log()
        assert float(lost.group(1)) < 0.8, lost.group(0)  # the idle pace's timeout, 0.4 s
    finally:
        fc.stop()  # first, as above
        sim.stop()


MISSION_END_US = 6_000_000  # the traced flights are 6 s missions started at sim time 0


def _flight_trace(tap: Tap):
    """Bit-exact sequences of the running states and the armed commands of the mission.

    After the mission the vehicle holds and lockstep keeps running as fast as it can, so
    only the mission window [0, 6 s] is compared.
    """
    states = {}
    for m in tap.of("TANDEM_SIM_STATE"):
        if m.sim_status != mav.TANDEM_SIM_STATUS_WAITING and m.time_usec <= MISSION_END_US:
            states[m.time_usec] = m.get_payload()
    commands = {
        m.time_usec: m.get_payload()
        for m in tap.of("HIL_ACTUATOR_CONTROLS")
        if m.time_usec < MISSION_END_US
    }
    return sorted(states.items()), sorted(commands.items())


def _fly_traced(cfg, log_dir, *fly_args):
    sim, fc = start_nodes(cfg, log_dir)
    tap = Tap(cfg, ["TANDEM_SIM_STATE", "HIL_ACTUATOR_CONTROLS", "MISSION_REQUEST_INT"])
    try:
        fly = gcs(cfg, "fly", "spiral", "--no-blend", "--duration", "6", "--json", *fly_args)
        assert fly.returncode == 0, fly.stderr
        time.sleep(0.3)
        requests = len(tap.of("MISSION_REQUEST_INT"))
        return _flight_trace(tap), requests, summary_of(fly)
    finally:
        tap.close()
        assert (sim.stop(), fc.stop()) == (0, 0)  # both stopped, whatever the first says


def test_lockstep_is_deterministic_and_survives_20_percent_link_loss(tmp_path):
    """Flight a alone (its 61 requests: no re-request on a quiet machine), then b (a repeat)
    and c (20 % of the ground link lost) side by side, each in a fresh stack on a config of
    its own (the same edits; its own ports and key ring): lockstep flights do not depend on
    the wall clock, and lost frames and a loaded machine only add re-requests to c's count."""

    def config(name):
        (tmp_path / name).mkdir()
        return make_config_dir(
            tmp_path / name,
            **{"fc.toml": [(r"^mission_item_timeout_s = .*$", "mission_item_timeout_s = 0.05")]},
        )

    cfg_a, cfg_b, cfg_c = config("a"), config("b"), config("c")
    (a_states, a_cmds), a_requests, a = _fly_traced(cfg_a, tmp_path / "a")
    with ThreadPoolExecutor(2) as pool:
        b_run = pool.submit(_fly_traced, cfg_b, tmp_path / "b")
        c_run = pool.submit(_fly_traced, cfg_c, tmp_path / "c", "--drop", "0.2", "--drop-seed", "7")
        (b_states, b_cmds), _, _ = b_run.result()
        (c_states, c_cmds), c_requests, c = c_run.result()
    steps = load_timing().actuator_steps  # a state and a command per actuator period
    assert len(a_states) == 30 * steps and len(a_cmds) == 30 * steps
    assert a_states == b_states and a_cmds == b_cmds  # bit for bit
    # 61 waypoints: every item requested once without loss (in blocks, answered in batches:
    # a lost batch of answers is re-requested whole, tests/test_mission_server.py)
    assert a_requests == 61
    assert c_requests >= a_requests
    assert c_states == a_states and c_cmds == a_cmds
    assert c["rmse_m"] == a["rmse_m"]


def test_realtime_flight_tracks_on_the_wall_clock(cfg, tmp_path):
    """`up --realtime`: wall-clock pacing, a schedule-anchored 5 Hz timer, 15 s of flight.

    Commands are stamped with the sim time they take effect at, so the flight tracks as in
    lockstep when commands arrive within their lead; a late one is counted and the fc predicts
    over the longer lead (a loaded machine may miss a deadline: that is counted, not failed).
    """
    up = subprocess.Popen(
        [
            str(BIN / "tandem-gcs"),
            "up",
            "--realtime",
            "--config",
            str(cfg),
            "--log-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0
        fly = gcs(cfg, "fly", "spiral", "--duration", "15", "--json", timeout=120)
        assert fly.returncode == 0, fly.stderr
        s = summary_of(fly)
        assert s["result"] == "completed"
        assert isinstance(s["missed_deadlines"], int) and s["missed_deadlines"] >= 0
        assert 0 < s["latency_ms"]["p50"] <= s["latency_ms"]["p99"]
        assert s["wall_s"] >= 14.0  # paced by the wall clock
        assert s["ticks"] >= 70
        # 5.1 mm idle (15 s: the blend is in the last 10 s); a real-time regression showed 21.5
        assert s["rmse_clipped_last10_m"] <= 0.01, s["rmse_clipped_last10_m"]
    finally:
        up.send_signal(signal.SIGTERM)
        _, err = up.communicate(timeout=30)
    assert up.returncode == 0, err


def test_bad_csv_exits_2_naming_the_line_before_connecting(tmp_path):
    cfg = make_config_dir(tmp_path)  # no stack runs on these ports
    path = tmp_path / "bad.csv"
    path.write_text("t,x,y,z\n0,0,0,0\n1,0.5,oops,0\n")
    result = gcs(cfg, "fly", "csv", str(path))
    assert result.returncode == 2
    assert f"{path}:3:" in result.stderr and "not a number" in result.stderr
    missing = gcs(cfg, "status", "--timeout", "1")  # no stack: said at once (issue 26)
    assert missing.returncode == 3 and "no stack here: nothing listens" in missing.stderr
    nobody = gcs(cfg, "fly", "spiral", "--timeout", "1")
    assert nobody.returncode == 3 and "no stack here: nothing listens" in nobody.stderr


def test_commands_needing_arming_are_refused_with_the_ack_result(cfg, tmp_path):
    sim, fc = start_nodes(cfg, tmp_path)
    try:
        # as PX4: HOLD while disarmed is accepted (clears a pending mission)
        hold = gcs(cfg, "hold")
        assert hold.returncode == 0, hold.stderr
        goto = gcs(cfg, "goto", "0", "0", "1")
        assert goto.returncode == 1 and "disarmed" in goto.stderr
        assert gcs(cfg, "arm").returncode == 0
        assert gcs(cfg, "hold").returncode == 0
        disarm = gcs(cfg, "disarm")
        assert disarm.returncode == 1 and "refused: DENIED" in disarm.stderr
        # garbage parameters are refused, never fatal
        tap = Tap(cfg, ["COMMAND_ACK"], identity=keys.GROUND_STATION)
        try:
            for command, params in (
                (mav.MAV_CMD_DO_SET_MODE, (1.0, float("nan"))),
                (mav.MAV_CMD_COMPONENT_ARM_DISARM, (float("inf"), 0.0)),
                (mav.MAV_CMD_TANDEM_SET_CONTROLLER, (float("nan"),)),
            ):
                p = list(params) + [0.0] * (7 - len(params))
                tap.bus.publish(mav.MAVLink_command_long_message(1, 1, command, 0, *p))
            assert tap.wait_for(lambda: len(tap.of("COMMAND_ACK")) >= 3, 10)
            assert {a.result for a in tap.of("COMMAND_ACK")} == {mav.MAV_RESULT_DENIED}
        finally:
            tap.close()
        assert fc.alive() and gcs(cfg, "status").returncode == 0
    finally:
        assert (sim.stop(), fc.stop()) == (0, 0)  # both stopped, whatever the first says


def test_killed_fc_pauses_the_sim_and_a_restarted_fc_takes_hold(cfg, tmp_path):
    sim, fc = start_nodes(cfg, tmp_path, ["--speed", "1"])
    nodes = []  # started in the test, stopped whatever happens
    tap = Tap(cfg, ["TANDEM_SIM_STATE", "HEARTBEAT", "STATUSTEXT"])
    fly = subprocess.Popen(
        [str(BIN / "tandem-gcs"), "fly", "spiral", "--config", str(cfg), "--json"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert tap.wait_for(lambda: any(m.tick >= 5 for m in tap.of("TANDEM_SIM_STATE")), 30)
        fc.stop(signal.SIGKILL)
        assert tap.wait_for(
            lambda: any(
                m.sim_status == mav.TANDEM_SIM_STATUS_PAUSED for m in tap.of("TANDEM_SIM_STATE")
            ),
            15,
        ), sim.log()
        assert sim.alive()
        assert "paused" in sim.log()
        paused_tick = max(m.tick for m in tap.of("TANDEM_SIM_STATE"))
        fly.kill()
        beats_before = len(tap.of("HEARTBEAT"))
        fc2 = Node("fc2", ["tandem-fc", "run", "--config", str(cfg)], tmp_path)
        nodes.append(fc2)
        assert gcs(cfg, "ping", "--node", "fc", "--timeout", "60").returncode == 0

        def fc2_beats():  # the tap's session re-connects to the new fc's port by itself
            return [
                m
                for m in tap.of("HEARTBEAT")[beats_before:]
                if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
            ]

        assert tap.wait_for(lambda: len(fc2_beats()) >= 2, 30)
        assert all(m.custom_mode == mav.TANDEM_MODE_STANDBY for m in fc2_beats())
        assert not any(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED for m in fc2_beats())
        # in STANDBY the new controller sends nothing: the sim stays paused
        assert max(m.tick for m in tap.of("TANDEM_SIM_STATE")) == paused_tick
        assert gcs(cfg, "arm").returncode == 0
        assert gcs(cfg, "hold").returncode == 0
        assert tap.wait_for(
            lambda: max(m.tick for m in tap.of("TANDEM_SIM_STATE")) >= paused_tick + 10, 30
        )
        last = tap.of("TANDEM_SIM_STATE")[-1]
        assert last.sim_status == mav.TANDEM_SIM_STATUS_RUNNING
        assert fc2.stop() == 0
    finally:
        fly.kill()
        tap.close()
        for node in nodes:
            node.stop()
        assert sim.stop() == 0


def test_lockstep_recovers_lost_actuator_frames(tmp_path):
    """1 % of the fc's HIL_ACTUATOR_CONTROLS frames dropped (of 600: a command per actuator
    period): the sim pauses on each loss and the fc answers the re-published state again, so
    the flight still completes."""
    cfg = make_config_dir(
        tmp_path,
        **{
            "bus.toml": [
                (r"^drop_fraction = .*$", "drop_fraction = 0.01"),
                (r"^drop_seed = .*$", "drop_seed = 3"),
                (r"^drop_names = .*$", 'drop_names = ["HIL_ACTUATOR_CONTROLS"]'),
            ],
            "sim.toml": [(r"^command_timeout_s = .*$", "command_timeout_s = 0.3")],
        },
    )
    sim, fc = start_nodes(cfg, tmp_path)
    try:
        fly = gcs(cfg, "fly", "spiral", "--duration", "6", "--json")
        assert fly.returncode == 0, fly.stderr
        s = summary_of(fly)
        assert s["result"] == "completed" and s["ticks"] == 30
        assert "paused" in sim.log()  # frames really were lost
    finally:
        assert (sim.stop(), fc.stop()) == (0, 0)  # both stopped, whatever the first says
