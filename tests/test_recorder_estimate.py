"""The recorder's views of the fc's estimate (issue 22): TANDEM_ESTIMATE is kept raw, drawn
beside the truth's plots (``.../estimate``) and in the estimator tab of the default layout."""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from ground.rrd_reader import read_recording
from messages import keys
from messages.dialect import mavlink as mav
from recorder.blueprint import default_blueprint
from recorder.config import load_recorder_config
from recorder.views import FlightLog
from tests.sil import make_config_dir
from tests.test_recorder import _static, entity_rows, verify


def _estimate(k: int):
    x = np.zeros(26)
    x[0] = 0.01 * k  # payload x
    msg = mav.MAVLink_tandem_estimate_message(
        time_usec=20_000 * k,
        x=x.tolist(),
        std=[1e-4] * 26,
        gyro_bias=[0.001] * 6,
        flags=mav.TANDEM_ESTIMATOR_MOCAP_QUAD1 | mav.TANDEM_ESTIMATOR_MOCAP_QUAD2,
        innovation_ratio=0.1 * k,
    )
    msg.pack(mav.MAVLink(None, srcSystem=keys.FLIGHT_CONTROLLER.sysid, srcComponent=1))
    return msg


def test_the_estimate_is_recorded_raw_and_drawn_beside_the_truth(tmp_path):
    cfg = make_config_dir(tmp_path)
    path = tmp_path / "e.rrd"
    log = FlightLog(path, None, _static(cfg), load_recorder_config(cfg))
    for k in range(12):
        log.log(_estimate(k), k, 1000.0 + k)
    log.flush()
    assert log.close("closed") == path
    verify(path)
    table = read_recording(path).table(keys.FLIGHT_CONTROLLER, "TANDEM_ESTIMATE")
    assert len(table) == 12
    assert np.allclose(table.fields["x"][:, 0], 0.01 * np.arange(12))
    for entity in (
        "plots/payload/x/estimate",
        "plots/alpha/estimate",
        "plots/euler/quad2/estimate",
        "plots/estimator/innovation_ratio",
        "plots/estimator/payload_std_mm",
        "plots/estimator/gyro_bias_deg_s",
    ):
        assert entity_rows(path, entity) == 12, entity


def test_the_imu_biases_are_recorded_raw_and_drawn(tmp_path):
    cfg = make_config_dir(tmp_path)
    path = tmp_path / "b.rrd"
    log = FlightLog(path, None, _static(cfg), load_recorder_config(cfg))
    for k in range(5):
        msg = mav.MAVLink_tandem_imu_bias_message(
            time_usec=200_000 * k,
            accel_bias=[0.1 * k, 0.0, 0.0, 0.0, 0.0, -0.2],
            accel_bias_std=[0.01] * 6,
            gyro_bias=[0.001] * 6,
            gyro_bias_std=[1e-4] * 6,
        )
        msg.pack(mav.MAVLink(None, srcSystem=keys.FLIGHT_CONTROLLER.sysid, srcComponent=1))
        log.log(msg, k, 1000.0 + k)
    log.flush()
    assert log.close("closed") == path
    verify(path)
    table = read_recording(path).table(keys.FLIGHT_CONTROLLER, "TANDEM_IMU_BIAS")
    assert np.allclose(table.fields["accel_bias"][:, 0], 0.1 * np.arange(5))
    for entity in ("plots/estimator/accel_bias_m_s2", "plots/estimator/accel_bias_std_m_s2"):
        assert entity_rows(path, entity) == 5, entity


def test_the_default_layout_has_an_estimator_tab():
    blueprint = default_blueprint()
    names = []

    def walk(node):
        name = getattr(node, "name", None)
        if name is not None:
            names.append(str(name))
        for child in getattr(node, "contents", None) or []:
            walk(child)

    walk(blueprint.root_container)
    assert "estimator" in names and isinstance(blueprint, rrb.Blueprint)
