"""Issue 22 end to end: a lockstep flight of real processes (tandem-sim's sensor models ->
HIGHRES_IMU / TANDEM_MOCAP -> tandem-fc's EKF) completes within its limits, the estimate
tracks the truth the fc never sees, and a 0.5 s motion-capture dropout mid-flight is
survived, flagged in TANDEM_ESTIMATE and said by STATUSTEXT both ways."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flight.estimator import state_of
from messages.dialect import mavlink as mav
from messages.state import decode_sim_state
from tests.sil import Node, Tap, gcs, make_config_dir, wait_heard

pytestmark = pytest.mark.slow

DROPOUT = (4.0, 0.5)  # s of sim time: start, length (the blend-in is over, the spiral on)


def fly(tmp, sensors: str, taps=()):
    """An 8 s spiral on a fresh lockstep stack: (summary, exit code, tap or None)."""
    edits = {}
    if sensors == "simulated":
        edits["sim.toml"] = [(r"^dropouts = \[\]", f"dropouts = [[{DROPOUT[0]}, {DROPOUT[1]}]]")]
    cfg = make_config_dir(tmp, sensors=sensors, **edits)
    logs = tmp / "logs"
    logs.mkdir()
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], logs)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], logs)
    tap = Tap(cfg, list(taps)) if taps else None
    try:  # fly fails fast on a stack not listening yet (issue 26): wait for its nodes
        assert wait_heard(cfg), "sim and fc not heard"
        result = gcs(cfg, "fly", "spiral", "--duration", "8", "--json", "--timeout", "90")
        lines = [ln for ln in result.stdout.splitlines() if ln.strip()]
        assert lines, result.stderr
        return json.loads(lines[-1]), result.returncode, tap
    finally:
        if tap is not None:
            tap.bus.close()
        fc.stop()
        sim.stop()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    names = ["TANDEM_ESTIMATE", "TANDEM_SIM_STATE", "STATUSTEXT"]
    return fly(tmp_path_factory.mktemp("sensors"), "simulated", names)


def test_a_flight_on_sensors_completes_and_tracks_as_on_the_truth(flight, tmp_path):
    summary, code, _ = flight
    assert code == 0 and summary["result"] == "completed", summary  # within its limits
    truth, truth_code, _ = fly(tmp_path, "truth")
    assert truth_code == 0
    ratio = summary["rmse_clipped_last10_m"] / truth["rmse_clipped_last10_m"]
    assert ratio <= 1.25, (summary["rmse_clipped_last10_m"], truth["rmse_clipped_last10_m"])


def test_the_estimate_tracks_the_truth_outside_the_dropout(flight):
    _, _, tap = flight
    truth = {}
    for m in tap.of("TANDEM_SIM_STATE"):
        s = decode_sim_state(m)
        truth[m.time_usec] = state_of(s)
    estimates = [e for e in tap.of("TANDEM_ESTIMATE") if e.time_usec in truth]
    start, end = DROPOUT[0] * 1e6, (DROPOUT[0] + DROPOUT[1] + 0.5) * 1e6
    scored = [e for e in estimates if e.time_usec > 1e6 and not start <= e.time_usec <= end]
    assert len(scored) > 200  # 50 Hz over ~6 s
    err = np.array([np.array(e.x) - truth[e.time_usec] for e in scored])
    payload_mm = 1e3 * np.sqrt(np.mean(np.sum(err[:, [0, 2, 4]] ** 2, axis=1)))
    cable_deg = math.degrees(np.sqrt(np.mean(err[:, [6, 8, 16, 18]] ** 2)))
    attitude_deg = math.degrees(np.sqrt(np.mean(err[:, [10, 12, 14, 20, 22, 24]] ** 2)))
    assert payload_mm < 1.0 and cable_deg < 0.5 and attitude_deg < 0.3
    std = np.array([e.std for e in scored])
    nees = np.mean(np.sum((err[:, [0, 2, 4]] / std[:, [0, 2, 4]]) ** 2, axis=1))
    assert 0.3 < nees < 10.0, nees  # payload position: of the order of its 3 dof


def test_the_dropout_is_flagged_and_said(flight):
    _, _, tap = flight
    lost = mav.TANDEM_ESTIMATOR_MOCAP_LOST
    flagged = [e.time_usec * 1e-6 for e in tap.of("TANDEM_ESTIMATE") if e.flags & lost]
    assert flagged and DROPOUT[0] <= min(flagged) <= DROPOUT[0] + 0.3
    assert max(flagged) <= DROPOUT[0] + DROPOUT[1] + 0.1
    texts = [str(t.text) for t in tap.of("STATUSTEXT")]
    assert any("no motion capture" in t for t in texts), texts
    assert any("motion capture back" in t for t in texts), texts
