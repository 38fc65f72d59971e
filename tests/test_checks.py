"""Input checks before anything moves (issue 13): geofence, reach, wire limits, CSVs, trim."""

from __future__ import annotations

import re

import numpy as np
import pytest

from common.config import ConfigError
from common.reach import ReachError, check_legs, check_mission, hermite_extremes, load_reach
from common.vehicle import load_vehicle
from ground.checks import (
    MISSION_ITEMS_MAX,
    CheckError,
    check_target,
    check_wire_numbers,
    mission_times,
    mission_waypoints,
)
from ground.csv_mission import CsvError, load_waypoints_csv
from ground.trajectories import Blended, Figure8, Line, Spiral
from tests.sil import make_config_dir

SPACING = 0.1


@pytest.fixture(scope="module")
def reach():
    return load_reach()


def test_the_papers_flights_pass(reach):
    limits, fence = reach
    origin = (0.0, 0.0, 0.0)
    for traj in (Spiral(), Figure8(), Blended(Spiral(), origin, 5.0), Blended(Figure8(), origin)):
        times, pos, vel = mission_waypoints(traj, SPACING, limits, fence, start_m=origin)
        assert len(times) == 301 and pos.shape == (301, 3)
    # the paper's step start: the spiral begins 1 m from the payload at rest
    mission_waypoints(Spiral(), SPACING, limits, fence, start_m=origin)


def test_hermite_extremes_match_closed_forms():
    # a circle r = 1 m, T = 20 s sampled densely: speed r w, acceleration r w^2
    w = 2 * np.pi / 20
    t = np.arange(0, 20.01, 0.1)
    pos = np.stack([np.cos(w * t), np.sin(w * t), 0 * t], axis=1)
    vel = np.stack([-w * np.sin(w * t), w * np.cos(w * t), 0 * t], axis=1)
    speed, accel = hermite_extremes(t, pos, vel)
    assert np.allclose(speed, w, rtol=1e-3) and np.allclose(accel, w**2, rtol=2e-2)


def test_targets_outside_the_geofence_are_refused_naming_the_point(reach):
    _, fence = reach
    for target in ((100.0, 0.0, 0.0), (0.0, 0.0, -100.0)):
        with pytest.raises(CheckError, match="outside the geofence"):
            check_target(target, fence)
    check_target((1.0, 0.5, 1.0), fence)
    with pytest.raises(CheckError, match=re.escape("X = 1e+39 does not fit the wire")):
        check_target((1e39, 0.0, 0.0), fence)


def test_numbers_the_wire_cannot_carry_are_named():
    with pytest.raises(CheckError, match="--radius must be a finite number"):
        check_wire_numbers({"--radius": float("nan")})
    with pytest.raises(CheckError, match=re.escape("--period = 1e+40 does not fit")):
        check_wire_numbers({"--period": 1e40})
    check_wire_numbers({"--period": 20.0, "--climb": None})


@pytest.mark.parametrize("duration", [7000.0, 1e9])
def test_missions_longer_than_the_wire_holds_are_refused_before_sampling(duration):
    with pytest.raises(
        CheckError, match=re.escape(f"--duration {duration:g} s needs") + ".* at most 65535"
    ):
        mission_times(duration, SPACING)
    assert len(mission_times(6553.0, SPACING)) <= MISSION_ITEMS_MAX


@pytest.mark.parametrize("duration", [1.0, 1.0 + 1e-8, 1.0 + 4e-4, 1.0 + 2e-3, 0.9999998, 6552.9])
def test_waypoint_times_stay_apart_as_float32_on_the_wire(duration):
    """An end just after a sample (a line from a payload a few um off its pose) replaced it;
    kept as a waypoint of its own it reached the fc as the same float32 time (INVALID)."""
    times = mission_times(duration, SPACING)
    assert times[0] == 0.0 and times[-1] == pytest.approx(duration, abs=1e-9)
    assert np.all(np.diff(times.astype(np.float32)) > 0)
    assert np.diff(times).max() <= SPACING + 1e-3


def test_a_far_line_end_is_refused_before_sampling(reach):
    limits, fence = reach
    with pytest.raises(CheckError, match="the line's end .* outside the geofence"):
        mission_waypoints(Line((0, 0, 0), (1e9, 0, 0)), SPACING, limits, fence, (0, 0, 0))
    with pytest.raises(CheckError, match="speed of 2 m/s"):
        mission_waypoints(Line((0, 0, 0), (5, 0, 0), 2.0), SPACING, limits, fence, (0, 0, 0))


def test_reach_speed_acceleration_and_step(reach):
    limits, fence = reach
    with pytest.raises(CheckError, match=r"speed of .* m/s: the vehicle tracks at most 1 m/s"):
        mission_waypoints(Spiral(radius_m=4.0, period_s=10.0), SPACING, limits, fence)
    with pytest.raises(CheckError, match=r"acceleration of .* m/s\^2"):
        mission_waypoints(Figure8(size_m=0.3, period_s=3.0), SPACING, limits, fence)
    with pytest.raises(CheckError, match="starts 5 m from the payload"):
        mission_waypoints(Spiral(), SPACING, limits, fence, start_m=(-4.0, 0.0, 0.0))
    with pytest.raises(CheckError, match="between waypoints .* leaves the geofence"):
        t = np.array([0.0, 1.0])
        v = np.array([[0.0, 0.0, 60.0], [0.0, 0.0, 60.0]])  # overshoots z between two points
        try:
            check_mission(t, np.array([[0, 0, 18.0], [0, 0, 18.0]]), v, limits, fence)
        except ReachError as exc:
            raise CheckError(str(exc)) from None


def _csv(tmp_path, text: str | bytes, name="m.csv"):
    path = tmp_path / name
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


def test_csv_far_away_huge_non_utf8_and_too_long_are_errors_naming_the_file(tmp_path, reach):
    limits, fence = reach
    far = load_waypoints_csv(_csv(tmp_path, "t,x,y,z\n0,0,0,0\n10,1000,0,0\n"))
    with pytest.raises(CheckError, match="waypoint .* outside the geofence"):
        mission_waypoints(far, SPACING, limits, fence, (0, 0, 0))
    high = load_waypoints_csv(_csv(tmp_path, "t,x,y,z\n0,0,0,0\n10,0,0,1e9\n"))
    with pytest.raises(CheckError, match="outside the geofence"):
        mission_waypoints(high, SPACING, limits, fence, (0, 0, 0))
    huge = load_waypoints_csv(_csv(tmp_path, "t,x,y,z\n0,0,0,0\n1,1e300,-1e300,0\n"))
    with pytest.raises(CheckError, match="outside the geofence"):
        mission_waypoints(huge, SPACING, limits, fence, (0, 0, 0))
    bad = _csv(tmp_path, b"t,x,y,z\n0,0,0,0\n1,\xff\xfe,0,0\n", "bad.csv")
    with pytest.raises(CsvError, match=rf"{re.escape(str(bad))}:3: not UTF-8"):
        load_waypoints_csv(bad)
    rows = "t,x,y,z\n" + "".join(f"{i},0,0,0\n" for i in range(MISSION_ITEMS_MAX + 1))
    with pytest.raises(CsvError, match="more than 65535 waypoints"):
        load_waypoints_csv(_csv(tmp_path, rows, "long.csv"))


def test_csv_legs_are_judged_on_their_own_waypoints(tmp_path, reach):
    limits, fence = reach
    square = "t,x,y,z\n0,0,0,0\n5,1,0,0\n10,1,1,0\n15,0,1,0\n20,0,0,0\n"  # 0.2 m/s, sharp corners
    mission_waypoints(load_waypoints_csv(_csv(tmp_path, square)), SPACING, limits, fence, (0, 0, 0))
    with pytest.raises(ReachError, match="at waypoint 2 .* 1.8 m/s\\^2"):  # 0.9 m/s reversed in 1 s
        pts = [[0, 0, 0], [2.7, 0, 0], [3.6, 0, 0], [2.7, 0, 0], [2.7, 0, 0]]
        check_legs([0, 3, 4, 5, 8], pts, limits)
    with pytest.raises(ReachError, match="waypoints 0 -> 1 .* ask for 3 m/s"):
        check_legs([0, 1], [[0, 0, 0], [3, 0, 0]], limits)
    far_start = load_waypoints_csv(_csv(tmp_path, "t,x,y,z\n0,8,0,0\n10,8,1,0\n"))
    with pytest.raises(CheckError, match="blending 8 m in over 5 s"):
        mission_waypoints(Blended(far_start, (0, 0, 0), 5.0), SPACING, limits, fence, (0, 0, 0))


def test_a_vehicle_that_cannot_trim_fails_naming_file_and_key(tmp_path):
    cfg = make_config_dir(
        tmp_path,
        **{"vehicle.toml": [(r"^rotor_speed_max = .*$", "rotor_speed_max = 300.0")]},
    )
    with pytest.raises(
        ConfigError, match=r"vehicle\.toml.*rotor_speed_max = 300 rad/s cannot trim"
    ):
        load_vehicle(cfg)
    assert 440 < load_vehicle().hover_rotor_speed_floor < 449  # below the 449 rad/s trim


def test_a_default_blend_from_far_away_is_lengthened_and_an_asked_one_refused():
    """The second spiral in a row starts 3 m below where the first ended: blended in over
    5 s it needs ~1.1 m/s, past the vehicle's 1 m/s; fly's default blend then takes the
    first longer one that fits, an asked --blend is refused naming the speed."""
    from ground.flight import UsageError, _checked_mission

    limits, fence = load_reach()
    spiral = Spiral(1.0, 20.0, 0.1, 30.0)
    end, _ = spiral.sample(30.0)  # (1, 0, 3): where the last spiral left the payload
    flown, blend_s, (times, pos, vel) = _checked_mission(spiral, end, 5.0, True, limits, fence)
    assert blend_s == 7.5 and isinstance(flown, Blended) and flown.blend_s == 7.5
    assert np.allclose(pos[0], end) and np.linalg.norm(vel, axis=1).max() <= limits.speed_max_m_s
    with pytest.raises(UsageError, match=r"speed of 1\.\d+ m/s"):
        _checked_mission(spiral, end, 5.0, False, limits, fence)
    near = spiral.sample(0.0)[0]  # from the spiral's own start the asked blend is kept
    assert _checked_mission(spiral, near, 5.0, True, limits, fence)[1] == 5.0
    assert _checked_mission(spiral, near, None, True, limits, fence)[0] is spiral
