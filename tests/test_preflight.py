"""`up` / `demo`'s config check (ground/preflight.py): the nodes' own checks, run in one
interpreter, still refuse each node's bad file by name (issue 26), and the first in
NODE_CHECKS' order is the one said; a pass is remembered for the same files and code only."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from common.config import ConfigError
from ground import preflight
from ground.preflight import check_config

ROOT = Path(__file__).resolve().parent.parent


def edited_config(tmp: Path, edits: dict[str, tuple[str, str]]) -> Path:
    """A copy of config/ (without its key ring) with ``file: (regex, replacement)`` applied."""
    cfg = tmp / "config"
    shutil.copytree(ROOT / "config", cfg, ignore=shutil.ignore_patterns("keys"))
    for name, (pattern, repl) in edits.items():
        text, n = re.subn(pattern, repl, (cfg / name).read_text(), flags=re.M)
        assert n == 1, f"{name}: {pattern!r} not found"
        (cfg / name).write_text(text)
    return cfg


SIM_BAD = ("sim.toml", (r"^payload_mass = 1\.0", 'payload_mass = "heavy"'))
RECORDER_BAD = ("recorder.toml", (r"^trail_points = 150", "trail_points = -3"))


@pytest.mark.parametrize(
    ("edits", "said"),
    [
        (dict([RECORDER_BAD]), r"recorder\.toml: trail_points: -3 points out of range"),
        (dict([SIM_BAD, RECORDER_BAD]), r"sim\.toml: plant\.payload_mass: expected a number"),
    ],
)
def test_a_node_file_that_its_node_refuses_is_a_config_error_naming_it(tmp_path, edits, said):
    cfg = edited_config(tmp_path, edits)
    with pytest.raises(ConfigError, match=said):
        check_config(cfg)


def test_the_shipped_config_passes(tmp_path):
    check_config(edited_config(tmp_path, {}))


def test_a_passed_check_is_remembered_until_a_file_changes(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    cfg = edited_config(tmp_path, {})
    check_config(cfg)
    assert [p.name for p in preflight.passed_dir().iterdir()] == [preflight.check_key(cfg, None)]
    # with the node checks unable to run, only a remembered pass passes
    monkeypatch.setattr(preflight, "CHECK_RUNNER", "raise SystemExit(5)")
    check_config(cfg)
    with pytest.raises(ConfigError, match=r"exit 5"):
        check_config(cfg, preset="paper")  # another preset: checked again
    monkeypatch.undo()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    name, (pattern, repl) = RECORDER_BAD
    path = cfg / name
    path.write_text(re.sub(pattern, repl, path.read_text(), flags=re.M))
    for _ in range(2):  # a failure is never remembered
        with pytest.raises(ConfigError, match=r"trail_points: -3 points out of range"):
            check_config(cfg)
    assert len(list(preflight.passed_dir().iterdir())) == 1


def test_the_remembered_check_is_keyed_by_the_code(tmp_path, monkeypatch):
    root = tmp_path / "tree"
    for package in preflight.CHECKED_CODE:
        (root / package).mkdir(parents=True)
        (root / package / "config.py").write_text("X = 1\n")
    monkeypatch.setattr(preflight, "PROJECT_ROOT", root)
    cfg = edited_config(tmp_path, {})
    before = preflight.check_key(cfg, None)
    assert preflight.check_key(cfg, None) == before
    (root / "sim" / "config.py").write_text("X = 22\n")  # another size (and mtime)
    assert preflight.check_key(cfg, None) != before
    monkeypatch.setenv("TANDEM_BUS_LISTEN", "tcp/127.0.0.1:7999")
    assert preflight.check_key(cfg, None) != preflight.check_key(cfg, "paper")


def test_without_a_home_every_check_runs_and_nothing_is_kept(tmp_path, monkeypatch):
    """No XDG_CACHE_HOME, no HOME, a uid without a passwd entry (a container's): Path.home
    raises; the check runs as it did before it was remembered."""

    def no_home(cls):
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(preflight.Path, "home", classmethod(no_home))
    cfg = edited_config(tmp_path, {})
    assert preflight.passed_dir() is None
    check_config(cfg)  # the checks ran and passed; nothing was kept anywhere
    name, (pattern, repl) = RECORDER_BAD
    path = cfg / name
    path.write_text(re.sub(pattern, repl, path.read_text(), flags=re.M))
    with pytest.raises(ConfigError, match=r"trail_points: -3 points out of range"):
        check_config(cfg)
