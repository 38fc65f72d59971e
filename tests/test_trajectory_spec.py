"""One trajectory spec (ground/trajectory_spec.py) for fly's arguments, a campaign's tables and
a case's JSON: each gives the same spec, the same fly arguments and the same flight options."""

from __future__ import annotations

import math
import re

import pytest

from ground.cli import build_parser
from ground.flight import UsageError
from ground.trajectories import Figure8, Hold, Spiral
from ground.trajectory_spec import SpecError, TrajectorySpec


def parsed(*argv: str) -> TrajectorySpec:
    return TrajectorySpec.from_args(build_parser().parse_args(["fly", *argv]))


@pytest.mark.parametrize(
    "argv",
    [
        ["spiral", "--radius", "0.5", "--no-blend"],
        ["spiral", "--blend", "2.5", "--duration", "12"],
        ["figure8", "--size", "0.8"],
        ["line", "1", "0", "0.5", "--speed", "0.3"],
        ["csv", "m.csv", "--blend", "3"],
    ],
)
def test_fly_arguments_and_back_give_the_same_spec(argv):
    spec = parsed(*argv)
    args = spec.to_args()
    assert args is not None and args[:2] == ["fly", argv[0]]
    again = parsed(*args[1:])
    assert again.kind == spec.kind and again.params == spec.params and again.file == spec.file


def test_a_campaign_case_flies_by_hand_with_the_arguments_it_always_had():
    case = {"name": "s", "kind": "spiral", "radius": 1.0, "period": 20.0, "climb": 0.1,
            "duration": 30.0, "blend": 0.0}  # fmt: skip
    assert TrajectorySpec.from_dict(case).to_args() == [
        "fly", "spiral", "--radius", "1.0", "--period", "20.0", "--climb", "0.1",
        "--duration", "30.0", "--no-blend",
    ]  # fmt: skip
    line = {"kind": "line", "x": 1.0, "y": 0.0, "z": 0.5, "speed": 0.2}
    assert TrajectorySpec.from_dict(line).to_args() == [
        "fly", "line", "1.0", "0.0", "0.5", "--speed", "0.2",
    ]  # fmt: skip
    assert TrajectorySpec.from_dict({"kind": "hover", "duration": 5.0}).to_args() is None


def test_a_campaign_table_gets_every_default_as_a_float_in_its_order():
    spec = TrajectorySpec.from_toml({"duration": 12, "kind": "figure8", "blend": 0})
    assert spec.to_dict() == {"kind": "figure8", "duration": 12.0, "blend": 0.0, "size": 1.0,
                              "period": 20.0}  # fmt: skip
    assert list(spec.to_dict()) == ["kind", "duration", "blend", "size", "period"]
    assert all(type(v) is float for v in spec.params.values())


@pytest.mark.parametrize(
    ("table", "param", "why"),
    [
        (
            {"kind": "circle"},
            "kind",
            "'circle' is not one of ['spiral', 'figure8', 'hover', 'line']",
        ),
        ({"kind": "csv"}, "kind", "not one of"),
        ({"kind": "hover", "radius": 1.0}, "radius", "unknown parameter of a hover"),
        ({"kind": "spiral", "period": "20"}, "period", "expected a finite number, got '20'"),
        ({"kind": "spiral", "climb": math.inf}, "climb", "expected a finite number"),
        ({"kind": "line", "speed": 0.0}, "speed", "must be positive, got 0.0"),
        ({"kind": "spiral", "blend": -1.0}, "blend", "must be >= 0 (0 = step start)"),
    ],
)
def test_a_bad_campaign_table_names_its_key(table, param, why):
    with pytest.raises(SpecError, match=re.escape(why)) as exc:
        TrajectorySpec.from_toml(table)
    assert exc.value.param == param


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["spiral", "--radius", "-1", "--blend", "-2"], "--blend must be a positive number"),
        (["spiral", "--radius", "-1"], "--radius must be a positive number, got -1.0"),
        (["spiral", "--climb", "nan"], "--climb must be a finite number, got nan"),
        (["figure8", "--period", "0"], "--period must be a positive number, got 0.0"),
        (["line", "1", "0", "0.5", "--speed", "inf"], "--speed must be a positive number"),
    ],
)
def test_fly_arguments_that_cannot_fly_are_usage_errors(argv, why):
    with pytest.raises(UsageError, match=re.escape(why)):
        parsed(*argv)


def test_what_a_spec_builds_and_how_it_is_flown():
    spiral = parsed("spiral", "--no-blend")
    assert spiral.build() == Spiral(1.0, 20.0, 0.1, 30.0)
    assert spiral.options().blend_s is None  # the step start
    fitted = parsed("figure8")  # no --blend: the default blend, lengthened when it must be
    assert fitted.build() == Figure8(1.0, 20.0, 30.0)
    assert fitted.options().blend_s == 5.0 and fitted.options().blend_fits
    line = parsed("line", "1", "0", "0.5")
    assert line.build() is None  # it starts where the payload is
    opts = line.options(preset="held")
    assert opts.line_to == (1.0, 0.0, 0.5) and opts.line_speed_m_s == 0.2
    assert opts.blend_s is None and opts.preset == "held"
    hover = TrajectorySpec.of("hover", duration=4.0)
    assert hover.build((0.0, 0.0, 1.0)) == Hold((0.0, 0.0, 1.0), 4.0)
    with pytest.raises(UsageError, match="a hover needs the position"):
        hover.build()
    with pytest.raises(UsageError, match="cannot read"):
        parsed("csv", "/nonexistent/m.csv").build()
