"""The packages pass mypy with the project's configuration (pyproject.toml [tool.mypy]:
default strictness plus check_untyped_defs; the per-module debt listed there).

mypy's cache lives in the environment (``<venv>/mypy-cache``), not in the project tree: a warm
run takes about a second, a cold one (a fresh venv, CI) ~11 s."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# pyproject's own list: paths given on mypy's command line replace its ``files`` (the test
# once listed six packages here and left recorder/ unchecked although pyproject named it)
PACKAGES = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]["files"]


def test_mypy_passes():
    try:
        import mypy  # noqa: F401
    except ImportError:
        pytest.fail("mypy is part of the test extra: pip install -e '.[test]'")
    cache = Path(sys.prefix) / "mypy-cache"
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--cache-dir", str(cache), *PACKAGES],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
