"""The bridge's pure cores that bridge/node.py calls, each without a bus or a socket:
the parameter table over ``Tunables``, the bus view and its telemetry, the drop reports."""

from __future__ import annotations

import pytest

from bridge.config import load_settings
from bridge.params import INT32, REAL32, wire_to_int32
from bridge.vehicle_params import Tunables, vehicle_params
from messages.dialect import mavlink as mav
from tests.sil import ROOT


@pytest.fixture(scope="module")
def settings():
    return load_settings(ROOT / "config")


def test_params_set_the_tunables_here_or_ask_the_fc(settings):
    tune = Tunables.of(settings)
    table = vehicle_params(settings, tune, sysid=1)
    assert table.set("TDM_WP_SPEED", 0.3, REAL32).text == ""
    assert tune.speed_m_s == pytest.approx(0.3)
    assert "must be in (0," in table.set("TDM_WP_SPEED", 99.0, REAL32).text
    assert tune.speed_m_s == pytest.approx(0.3)  # a refused value leaves it
    table.set("NAV_ACC_RAD", 0.25, REAL32)
    assert tune.limits.acceptance_radius_m == pytest.approx(0.25)
    table.set("NAV_DLL_ACT", 2.0, REAL32)  # REAL32 of an INT32 is taken as the number
    assert tune.dll_action == 2 and isinstance(tune.dll_action, int)
    # the fc's own: a command, and the value only once the fc accepted it
    outcome = table.set("GF_MAX_HOR_DIST", 7.5, REAL32)
    assert outcome.reply is None
    command, params = outcome.fc_command
    assert command == mav.MAV_CMD_TANDEM_SET_GEOFENCE
    assert params[:3] == (float(tune.gf_action), 7.5, tune.fence.max_ver_dist_m)
    assert tune.fence.max_hor_dist_m != 7.5
    tune.fc_accepted(command, params)
    assert tune.fence.max_hor_dist_m == 7.5
    law = table.read("TDM_CTRL_LAW", -1)
    assert wire_to_int32(law.param_value) == -1 and law.param_type == INT32  # not heard yet
    tune.fc_accepted(mav.MAV_CMD_TANDEM_SET_CONTROLLER, (1.0, 0, 0, 0, 0, 0, 0))
    assert wire_to_int32(table.read("TDM_CTRL_LAW", -1).param_value) == 1
