"""`up` / `demo`'s config check (ground/preflight.py): the nodes' own checks, run in one
interpreter, still refuse each node's bad file by name (issue 26), and the first in
NODE_CHECKS' order is the one said."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from common.config import ConfigError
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
