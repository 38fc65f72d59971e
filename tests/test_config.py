"""The config loader: every kind of bad input fails at start naming file and field."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass

import pytest

from common.config import ConfigError, default_config_dir, load_config, param
from common.vehicle import VehicleParams, load_vehicle


@dataclass(frozen=True)
class Inner:
    rate_hz: float = param(5.0, units="Hz", gt=0)


@dataclass(frozen=True)
class Outer:
    horizon: int = param(units="ticks", ge=1)
    name: str = param("x")
    weights: tuple[float, ...] = param((1.0,), ge=0)
    inner: Inner = param(Inner())


def write(tmp_path, text):
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_vehicle_defaults_are_table_ii():
    v = load_vehicle()
    assert (v.quad_mass, v.payload_mass, v.cable_length, v.arm_length) == (0.55, 0.2, 1.0, 0.17)
    assert v.thrust_coefficient == 8.0e-6 and v.rotor_speed_max == 700.0
    with pytest.raises(FrozenInstanceError):
        v.quad_mass = 1.0  # type: ignore[misc]


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_config(tmp_path / "nope.toml", Outer)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("horizon = 3\nhorizn = 4\n", r"c\.toml: horizn: unknown key"),
        ("name = 'a'\n", r"c\.toml: horizon: missing required key"),
        ("horizon = 'ten'\n", r"c\.toml: horizon: expected an integer"),
        ("horizon = 0\n", r"c\.toml: horizon: 0 ticks out of range \(must be >= 1\)"),
        ("horizon = 2\n[inner]\nrate_hz = -1\n", r"c\.toml: inner\.rate_hz: .*out of range"),
        ("horizon = 2\n[inner]\nrate = 1\n", r"c\.toml: inner\.rate: unknown key"),
        ("horizon = 2\nweights = [1, -2]\n", r"c\.toml: weights\[1\]: .*out of range"),
        ("horizon = 2\nweights = 3\n", r"c\.toml: weights: expected an array"),
        ("horizon = = 2\n", r"c\.toml: invalid TOML"),
        ("horizon = 2\ninner = 4\n", r"c\.toml: inner: expected a table"),
    ],
)
def test_bad_values_name_file_and_field(tmp_path, text, pattern):
    with pytest.raises(ConfigError, match=pattern):
        load_config(write(tmp_path, text), Outer)


def test_presets_override_and_unknown_preset(tmp_path):
    path = write(
        tmp_path, "horizon = 2\n[presets.long]\nhorizon = 20\n[presets.long.inner]\nrate_hz = 9\n"
    )
    assert load_config(path, Outer).horizon == 2
    long = load_config(path, Outer, preset="long")
    assert long.horizon == 20 and long.inner.rate_hz == 9.0
    with pytest.raises(ConfigError, match=r"presets\.short: unknown preset \(known: long\)"):
        load_config(path, Outer, preset="short")


def test_cross_field_check_names_file(tmp_path):
    src = (default_config_dir() / "vehicle.toml").read_text()
    path = write(tmp_path, src.replace("rotor_speed_max = 700.0", "rotor_speed_max = 0.0"))
    with pytest.raises(ConfigError, match=r"c\.toml: .*rotor_speed_max"):
        load_config(path, VehicleParams)
