"""Arming, modes and missions of tandem-fc's commander, and the mission reference's checks."""

from __future__ import annotations

import numpy as np
import pytest

from flight.commander import Commander, ModeChange
from flight.reference import MissionReference
from messages.vocabulary import Mode


def mission(offset=0.0):
    t = np.array([0.0, 1.0, 2.0])
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float) + offset
    return MissionReference(t, p, np.tile([1.0, 0, 0], (3, 1)))


def test_mission_selected_while_disarmed_starts_on_arm_then_holds_its_end():
    c = Commander(goto_speed_m_s=0.2)
    c.set_mission(mission(), t_s=0.0)
    assert c.start_mission(0.0).accepted and c.mode == Mode.STANDBY and c.mission_pending
    assert c.arm(np.zeros(3), 5.0).accepted and c.mode == Mode.MISSION
    np.testing.assert_allclose(c.reference_sample(5.0)(6.0)[0], [1, 0, 0])
    assert c.on_tick(np.zeros(3), 7.0) == ModeChange("MISSION complete: HOLD")
    assert c.mode == Mode.HOLD
    np.testing.assert_allclose(c.reference_sample(9.0)(9.0)[0], [2, 0, 0])


def test_new_upload_during_a_mission_holds_where_the_reference_was():
    c = Commander(goto_speed_m_s=0.2)
    c.set_mission(mission(), t_s=0.0)
    c.arm(np.zeros(3), 0.0)
    c.start_mission(0.0)
    c.set_mission(mission(offset=5.0), t_s=0.5)
    assert c.mode == Mode.HOLD
    held = c.reference_sample(0.5)(3.0)[0]
    np.testing.assert_allclose(held, mission().sample(0.5)[0])  # not the old mission's path
    assert c.start_mission(1.0).accepted and c.mode == Mode.MISSION
    np.testing.assert_allclose(c.reference_sample(1.0)(1.0)[0], [5, 5, 5])


def test_disarm_in_flight_needs_force_and_commands_need_arming():
    c = Commander(goto_speed_m_s=0.2)
    assert c.hold(np.zeros(3), 0.0).accepted and not c.armed  # HOLD disarmed: as PX4
    assert c.goto([1, 0, 0], np.zeros(3), 0.0).denied
    c.arm(np.zeros(3), 0.0)
    assert c.disarm(force=False, airborne=True).denied and c.armed
    assert not c.goto([np.nan, 0, 0], np.zeros(3), 0.0).accepted
    assert c.disarm(force=True, airborne=True).accepted and not c.armed


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_mission_reference_rejects_non_finite_times(bad):
    with pytest.raises(ValueError, match="finite"):
        MissionReference([0.0, bad], np.zeros((2, 3)), np.zeros((2, 3)))


def test_mission_reference_is_exact_at_the_waypoints():
    m = mission()
    for t, x in ((0.0, 0.0), (1.0, 1.0), (1.5, 1.5)):
        pos, vel = m.sample(t)
        np.testing.assert_allclose(pos, [x, 0, 0], atol=1e-12)
        np.testing.assert_allclose(vel, [1, 0, 0], atol=1e-12)
